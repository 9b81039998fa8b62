"""`FitReport`: what a NeRF fit reports, the schema of ``SCENE/fit.json`` and ``nerf/candidate.json``.

The report's fields are the file's keys, one for one: `to_json` gives the JSON object written,
`from_json` reads one back and refuses an object whose keys differ (a report of another
NS-Factory version). Nested records that only say what happened (the budget, the grid refresh,
the psnr curve, the held-out result, the space, the config) stay plain JSON; their keys are named
in each field's docstring. `compared_with` is a `FitSummary`, the few figures of a finished model
that `lifecycle.decide` weighs a new fit against.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from factory.errors import FactoryError


def _held(psnr: float | None) -> str:
    return f"held-out {psnr:.2f} dB" if isinstance(psnr, (int, float)) else "no held-out PSNR"


def _build(cls, data, what: str):
    """cls(**data) when data is an object with exactly cls's fields; FactoryError otherwise."""
    if not isinstance(data, dict):
        raise FactoryError(f"{what}: not a JSON object")
    names = {f.name for f in fields(cls)}
    missing, unknown = sorted(names - data.keys()), sorted(data.keys() - names)
    if missing or unknown:
        raise FactoryError(f"{what} from another NS-Factory version (missing {missing or 'none'}, "
                           f"unknown {unknown or 'none'})")
    return cls(**data)


@dataclass
class FitSummary:
    """The figures of a finished fit that another fit is weighed against (fit.json's compared_with)."""

    preset: str
    """the NeRF preset it was fitted with (config.preset)"""
    status: str
    """its report's status (always "done": only a finished model is compared with)"""
    steps: int
    """Adam steps done"""
    heldout_psnr: float | None
    """PSNR on the held-out views (dB); None without held-out views or when cut short"""
    heldout_views: list[int]
    """the scene frames held out (PSNRs compare only between fits that held out the same ones)"""

    def __str__(self) -> str:
        """"preset P, S steps, held-out X dB"."""
        return f"preset {self.preset}, {self.steps} steps, {_held(self.heldout_psnr)}"


@dataclass
class FitReport:
    """One fit's report. Seconds are wall clock; PSNRs in dB on colours in [0, 1]."""

    status: str
    """"evaluating" (fitted, held-out PSNR under way) | "done" | "interrupted" """
    interrupted_during: str | None
    """None | "fitting" | "grid refresh" | "held-out evaluation": where a stop came; "budget": the
    time budget ended the fit before fit.min_steps"""
    preset: str
    """the NeRF preset fitted (config.preset)"""
    steps: int
    """Adam steps done, resumed calls included"""
    target_steps: int
    """the steps the fit aims at (fit.steps)"""
    grid_growth: list[dict]
    """rows {step, resolution}: the tensorial grid's side from that step on ([] without fit.grow_from)"""
    seconds: float
    """time in the fitting steps only, resumed calls included"""
    wall_seconds: float
    """time of the calls so far (fitting, grid refresh, held-out PSNR), resumed ones added"""
    budget: dict | None
    """None (no fit.max_seconds) | {max_seconds, fit_seconds, finish_seconds} of the last call"""
    resumed_at: list[int]
    """the steps at which `resume_fit` went on ([] for a fit in one call)"""
    grid_refresh: dict
    """{points_per_side, points (lattice points done of points_per_side^3; 0: the grid of the last
    training update kept), seconds}"""
    psnr_curve: list[dict]
    """rows {step, seconds, train_psnr, heldout_psnr | None, heldout_pixels | None}, one per log step"""
    heldout_psnr: float | None
    """PSNR on the held-out views; None without them, before or without a representative evaluation"""
    heldout: dict | None
    """the held-out result (factory/nerf/heldout.py's record) | None"""
    heldout_views: list[int]
    """the scene frames held out (every fit.heldout_every-th)"""
    train_views: int
    """how many frames it was fitted on"""
    occupied_fraction: float
    """share of the occupancy grid's cells occupied at the end"""
    seen_fraction: float | None
    """share of the grid's cells at least occupancy.min_views training views see; None when min_views is 0"""
    depth_points: dict | None
    """with fit.depth: {points triangulated, rays kept, seconds} (factory/nerf/depth_prior.py); else None"""
    exposure: dict | None
    """with fit.exposure: {gain, bias} per training view (factory/nerf/exposure.py); else None"""
    device: str
    """the torch device it was fitted on"""
    space: dict
    """the scene's capture kind, what decided it, and the contraction, bound and background fitted
    with ("auto": taken from the kind, factory/nerf/space_model.py); with contraction "ndc" also
    ndc {ref_from_world, scale}"""
    config: dict
    """the NerfConfig as fitted, "auto" resolved (common.config.to_dict)"""
    outcome: str | None
    """None until done; then "first" | "better" | "forced" (it became the finished model) | "kept"
    (the finished model stayed and this is the candidate): factory/nerf/lifecycle.py"""
    compared_with: FitSummary | None
    """the finished model it was weighed against, None when there was none (or not yet settled)"""

    def to_json(self) -> dict:
        """The JSON object of fit.json / candidate.json."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> FitReport:
        """The report of a fit.json / candidate.json object; FactoryError when its keys are not this
        version's."""
        report = _build(cls, data, "fit report")
        if report.compared_with is not None:
            report.compared_with = _build(FitSummary, report.compared_with, "fit report's compared_with")
        return report

    def brief(self) -> FitSummary:
        """The figures another fit is weighed against."""
        return FitSummary(self.preset, self.status, self.steps, self.heldout_psnr, list(self.heldout_views))

    def summary(self) -> str:
        """"preset P, S steps, held-out X dB" ("S of T steps" while unfinished)."""
        if self.status == "done":
            return str(self.brief())
        return f"preset {self.preset}, {self.steps} of {self.target_steps} steps, {_held(self.heldout_psnr)}"
