"""Where a scene's fits live, and which one is the finished model the renderers load.

``SCENE/nerf/model.pt`` + ``SCENE/fit.json`` is the finished model (fit.json status "done"):
the only checkpoint `load_checkpoint`, `load_nerf` and the scene workers read. A fit never
writes it directly: it writes the candidate ``SCENE/nerf/candidate.pt`` + ``candidate.json``
(the same formats) and, once finished, the candidate replaces the finished model only when
there is none, when its held-out PSNR is higher, or when the caller forces it (`nsf scene fit
--force`; a job whose nerf.preset differs from the finished model's). The model it replaces
is kept as ``SCENE/nerf/previous.pt`` + ``previous.json`` (one generation: an older one is
overwritten). A finished candidate that is not better stays in candidate.pt beside the
finished model. Held-out PSNRs are compared only between fits that held out the same views.

The reports (fit.json, candidate.json, previous.json) are `FitReport`s (factory/nerf/report.py),
read back as None when missing, damaged or of another version's schema.

`settle` is crash-safe: model.pt always exists once there is one, and a kill between moving
candidate.pt and candidate.json into place is completed by the next `finished`.

A fit that has not finished (interrupted, or killed after its last step) leaves
``SCENE/nerf/resume.pt``: the training state `factory.nerf.fit.resume_fit` continues (plain
dicts of tensors, numbers and lists, loaded with ``torch.load(weights_only=True)``); it is
removed once a fit finishes.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import torch

from factory.errors import FactoryError
from factory.nerf.report import FitReport, FitSummary

RESUME_FORMAT = "nsf-nerf-resume/1"


def model_paths(scene_root: str | Path, which: str) -> tuple[Path, Path]:
    """(checkpoint, report) of `which`: "model" (the finished one), "candidate" or "previous"."""
    root = Path(scene_root)
    if which == "model":
        return root / "nerf" / "model.pt", root / "fit.json"
    return root / "nerf" / f"{which}.pt", root / "nerf" / f"{which}.json"


def resume_path(scene_root: str | Path) -> Path:
    return Path(scene_root) / "nerf" / "resume.pt"


def write_report(path: Path, report: FitReport) -> None:
    """A fit report as JSON, atomically (a kill mid-write leaves the previous one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report.to_json(), indent=1))
    tmp.replace(path)


def _read(path: Path) -> FitReport | None:
    """The report at path; None when missing, not JSON, or of another version's schema."""
    try:
        return FitReport.from_json(json.loads(path.read_text()))
    except (OSError, ValueError, FactoryError):
        return None


def read_report(scene_root: str | Path, which: str) -> FitReport | None:
    """The report of `which` when both its checkpoint and a readable report exist, else None."""
    ckpt, path = model_paths(scene_root, which)
    return _read(path) if ckpt.is_file() else None


def _recover(scene_root: str | Path) -> None:
    """Complete a `settle` killed after candidate.pt became model.pt but before candidate.json
    became fit.json (candidate.json done, with an outcome that replaces, and no candidate.pt)."""
    ckpt, path = model_paths(scene_root, "candidate")
    report = None if ckpt.exists() else _read(path)
    if report is not None and report.status == "done" and report.outcome not in (None, "kept"):
        try:
            os.replace(path, model_paths(scene_root, "model")[1])
        except FileNotFoundError:   # the settle itself (or another reader) completed it meanwhile
            return
        resume_path(scene_root).unlink(missing_ok=True)


def finished(scene_root: str | Path) -> FitReport | None:
    """fit.json of the scene's finished model, or None (no model.pt, or one an older version
    left from an interrupted fit); first completes a settle a kill cut short (`_recover`)."""
    _recover(scene_root)
    report = read_report(scene_root, "model")
    return report if report is not None and report.status == "done" else None


def interrupted(scene_root: str | Path) -> FitReport | None:
    """candidate.json of a fit `resume_fit` can continue, or None."""
    report = read_report(scene_root, "candidate")
    return report if report is not None and resume_path(scene_root).is_file() and report.status != "done" else None


def decide(new: FitSummary, old: FitSummary | None, force: bool) -> str:
    """Whether finished fit `new` replaces the finished model `old` -> "first" (there is none),
    "forced", "better" (higher held-out PSNR) or "kept" (old stays: not better, no PSNR on one
    side, or the two held out different views: PSNRs of different images do not compare)."""
    if old is None:
        return "first"
    if force:
        return "forced"
    a, b = new.heldout_psnr, old.heldout_psnr
    comparable = a is not None and b is not None and new.heldout_views == old.heldout_views
    return "better" if comparable and a > b else "kept"


def _keep_copy(src: Path, dst: Path) -> None:
    """dst becomes a copy of src (a hard link where the file system allows), src stays."""
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def settle(scene_root: str | Path, report: FitReport, force: bool) -> FitReport:
    """A finished candidate (written, status "done") replaces the finished model or stays a
    candidate (`decide`); resume.pt is removed -> report with "outcome" and "compared_with"
    (the finished model's report it was weighed against, or None), as written.

    Crash-safe order: candidate.json gets its outcome; the finished model is copied to
    previous.*; candidate.pt replaces model.pt (atomic: model.pt never goes missing);
    candidate.json replaces fit.json (a kill just before is completed by `finished`); resume.pt
    goes last."""
    old = finished(scene_root)
    old = None if old is None else old.brief()
    report = replace(report, outcome=decide(report.brief(), old, force), compared_with=old)
    ckpt, path = model_paths(scene_root, "candidate")
    write_report(path, report)
    if report.outcome != "kept":
        model_ckpt, model_report = model_paths(scene_root, "model")
        prev_ckpt, prev_report = model_paths(scene_root, "previous")
        if model_ckpt.is_file():
            _keep_copy(model_ckpt, prev_ckpt)
            if model_report.is_file():
                _keep_copy(model_report, prev_report)
        os.replace(ckpt, model_ckpt)
        os.replace(path, model_report)
    resume_path(scene_root).unlink(missing_ok=True)
    return report


def save_resume(scene_root: str | Path, state: dict) -> None:
    """The training state of an unfinished fit, atomically."""
    path = resume_path(scene_root)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".pt.tmp")
    torch.save({"format": RESUME_FORMAT, **state}, tmp)
    tmp.replace(path)


def load_resume(scene_root: str | Path) -> dict:
    """The training state `save_resume` wrote; FactoryError naming the fix when there is none."""
    root = Path(scene_root)
    path = resume_path(root)
    if interrupted(root) is None:
        raise FactoryError(f"scene {root.name!r}: no interrupted fit to resume ({path} missing); "
                           f"fit it with `nsf scene fit {root.name}`")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - any unpickling failure means a bad file
        state = None
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise FactoryError(f"{path}: unreadable fit state (damaged, or from another NS-Factory version); "
                           f"fit afresh with `nsf scene fit {root.name}`")
    return state
