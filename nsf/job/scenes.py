"""Scene entries of a job -> ready scenes in the workspace (made, added and fitted on first use).

`prepare_scenes` is idempotent: a scene folder that exists is not made or added again, and a
scene whose finished NeRF (fit.json status "done") is of the job's nerf.preset is not fitted
again. Otherwise (factory/nerf/lifecycle.py) an interrupted fit of the job's preset is resumed
within the job's fit.max_seconds, and anything else (no NeRF, a finished one of another
preset, an interrupted one of another preset) is fitted afresh with the job's nerf settings; a
finished model of another preset is replaced by the job's (kept as nerf/previous.pt). One line
per scene names the NeRF it uses (preset, steps, held-out PSNR, status). Ctrl-C or SIGTERM
during a fit keeps its steps as the candidate (resumed by the next `nsf run` or `nsf scene fit
--resume`), says so in one line and ends the command (KeyboardInterrupt, exit 130).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from common.device import resolve_device
from nsf.errors import JobError
from factory.nerf.config import NerfConfig
from nsf.jobconfig import OWN_GROUP, JobConfig, SceneGroup


@dataclass(frozen=True)
class SceneEntry:
    """One parsed scene entry. kind: ``workspace``, ``synth`` (layout, seed: None = the job's
    synth.seed) or ``capture`` (source)."""
    name: str
    kind: str
    layout: str = "room"
    source: str | None = None
    seed: int | None = None

    def synth_seed(self, config: JobConfig) -> int:
        """The seed this synth entry's scene is made with: its own, else the job's synth.seed."""
        return config.synth.seed if self.seed is None else self.seed


def parse_entry(text: str) -> SceneEntry:
    """``NAME`` | ``synth:NAME[:LAYOUT[:SEED]]`` | ``PATH`` | ``NAME=PATH`` -> SceneEntry."""
    text = str(text).strip()
    if text.startswith("synth:"):
        parts = text.split(":")
        seed = parts[3] if len(parts) == 4 else None
        if len(parts) not in (2, 3, 4) or not parts[1] or (seed is not None and not seed.isdigit()):
            raise JobError(f"scene entry {text!r}: expected synth:NAME, synth:NAME:LAYOUT or "
                           f"synth:NAME:LAYOUT:SEED (SEED a non-negative integer)")
        return SceneEntry(name=parts[1], kind="synth", layout=parts[2] if len(parts) >= 3 else "room",
                          seed=None if seed is None else int(seed))
    if "=" in text:
        name, source = text.split("=", 1)
        return SceneEntry(name=name.strip(), kind="capture", source=source.strip())
    if "/" in text or text.startswith((".", "~")):
        path = Path(text).expanduser()
        return SceneEntry(name=path.stem if path.suffix else path.name, kind="capture", source=str(path))
    return SceneEntry(name=text, kind="workspace")


def scene_root(workspace: str | Path, name: str) -> Path:
    return (Path(workspace) / "scenes" / name).resolve()


def _make(entry: SceneEntry, root: Path, workspace: Path, config: JobConfig) -> None:
    if entry.kind == "synth":
        from factory.scenes.synth import make_scene
        s = config.synth
        make_scene(root, entry.name, layout=entry.layout, n_views=s.views, width=s.width, height=s.height,
                   seed=entry.synth_seed(config), supersample=s.supersample, progress=True)
    else:
        from factory.scenes.scene_import import add_scene
        from nsf.scene_view import show_added
        show_added(add_scene(entry.source, workspace / "scenes", entry.name), Path(entry.source).expanduser())


def check_scene(entry: SceneEntry, workspace: str | Path, config: JobConfig) -> None:
    """JobError unless `prepare_scene` can make the scene ready: a workspace scene exists, a
    capture's source exists, and the exact renderer gets a procedural scene. Touches nothing."""
    root = scene_root(workspace, entry.name)
    exists = (root / "scene.json").is_file()
    if not exists and entry.kind == "workspace":
        raise JobError(f"scene {entry.name!r} not found in {Path(workspace) / 'scenes'}; add it (nsf scene add / "
                       f"nsf synth) or list it as synth:{entry.name} or NAME=CAPTURE_PATH")
    if not exists and entry.kind == "capture" and not Path(entry.source).expanduser().exists():
        raise JobError(f"scene {entry.name!r}: capture {entry.source} does not exist; check the path")
    procedural = (root / "synth.json").is_file() if exists else entry.kind == "synth"
    if config.workers.renderer == "exact" and not procedural:
        raise JobError(f"scene {entry.name!r}: workers.renderer is exact but it is not a procedural "
                       f"scene; use renderer nerf")


def prepare_scene(entry: SceneEntry, workspace: str | Path, config: JobConfig, device: str = "auto") -> Path:
    """Make or add the scene if missing, ready its NeRF (ready_nerf) -> the scene root (absolute)."""
    check_scene(entry, workspace, config)
    workspace = Path(workspace)
    root = scene_root(workspace, entry.name)
    if not (root / "scene.json").is_file():
        _make(entry, root, workspace, config)
    if config.workers.renderer == "exact":
        return root
    ready_nerf(entry.name, root, scene_group(config, entry.name).nerf, device)
    return root


def scene_group(config: JobConfig, name: str) -> SceneGroup:
    """The settings scene `name` is fitted and rendered with: those of the group listing it, else
    the job's own (a scene of the job's ``scenes``, or one `nsf attach` added)."""
    for group in config.groups.values():
        if any(parse_entry(entry).name == name for entry in group.scenes):
            return group
    return config.scene_groups()[OWN_GROUP]


def ready_nerf(name: str, root: Path, nerf: NerfConfig, device: str = "auto") -> None:
    """Use the scene's finished NeRF when it is of `nerf`'s preset (the job's or its group's
    nerf section), else resume or fit one with `nerf` (the module's rules); prints the one line
    naming the NeRF it uses, and whether it was fitted for other than `nerf`'s fit.steps (the
    job keeps it: a refit can take hours and need not end better; the line names the command).
    KeyboardInterrupt (its message the one line saying where the steps done are) when a signal
    stops the fit."""
    from factory.errors import FactoryError
    from factory.nerf import fit_scene, resume_fit
    from factory.nerf.lifecycle import finished, interrupted, model_paths
    from nsf.job.stopping import stop_on_signals
    preset, done, waiting = nerf.preset, finished(root), interrupted(root)
    fit = nerf.fit  # the budget: whichever of steps and seconds runs out first
    if done is not None and done.preset == preset:
        other = ("" if done.target_steps == fit.steps else
                 f"; it was fitted for {done.target_steps} steps, the job asks for {fit.steps}: `nsf scene fit "
                 f"{name} --preset {preset} --steps {fit.steps}` fits them (the better held-out PSNR stays)")
        print(f"nsf: scene {name!r} uses its NeRF: {done.summary()} (done){other}", flush=True)
        return
    seconds = f" / {fit.max_seconds:g} s" if fit.max_seconds > 0 else ""
    resume = waiting is not None and waiting.preset == preset
    if resume:
        print(f"nsf: scene {name!r} has an interrupted NeRF fit: resuming it ({waiting.summary()}{seconds})", flush=True)
    else:
        why = "has no NeRF" if done is None else f"has a NeRF of preset {done.preset}, not the job's"
        dropped = f"; the interrupted fit ({waiting.summary()}) is replaced" if waiting else ""
        kept = f"; the {done.preset} model will be kept as nerf/previous.pt" if done else ""
        print(f"nsf: scene {name!r} {why}: fitting it now (preset {preset}, {fit.steps} steps{seconds}){kept}{dropped}",
              flush=True)
    with stop_on_signals() as stop:
        # a finished model of another preset gives way: the job says which preset it renders
        kwargs = {"progress": True, "device": resolve_device(device), "stop": stop, "force": done is not None}
        report = resume_fit(root, fit.max_seconds, **kwargs) if resume else fit_scene(root, nerf, **kwargs)
    if report is not None and report.interrupted_during == "budget":
        raise FactoryError(f"scene {name!r}: nerf.fit.max_seconds {fit.max_seconds:g} s ended its NeRF fit at "
                           f"step {report.steps} (at least {fit.min_steps} needed; the machine may be busy); kept "
                           f"them: `nsf run` again or `nsf scene fit {name} --resume --seconds S` continues the fit")
    if report is None or report.status == "interrupted":
        kept = ("nothing new written" if report is None else
                f"kept its {report.steps} of {report.target_steps} steps in {model_paths(root, 'candidate')[0]}")
        raise KeyboardInterrupt(f"interrupted while fitting scene {name!r}: {kept}; `nsf run` again or "
                                f"`nsf scene fit {name} --resume` continues the fit")
    print(f"nsf: fitted scene {name!r} in {report.seconds:.1f} s; it uses that NeRF: {report.summary()} (done)",
          flush=True)


def prepare_scenes(config: JobConfig, workspace: str | Path, entries: list[str] | None = None) -> dict[str, Path]:
    """Every scene entry of the job and its groups (or `entries`) ready to render -> {scene name:
    root}. All of them are checked (`check_scene`) before the first is made or fitted."""
    parsed = parse_entries(entries if entries is not None else config.scene_entries())
    for entry in parsed:
        check_scene(entry, workspace, config)
    return {entry.name: prepare_scene(entry, workspace, config) for entry in parsed}


def parse_entries(texts: list[str]) -> list[SceneEntry]:
    """Scene entries parsed; JobError for a malformed one or a scene listed twice."""
    out: list[SceneEntry] = []
    for text in texts:
        entry = parse_entry(text)
        if any(e.name == entry.name for e in out):
            raise JobError(f"scene {entry.name!r} is listed twice in the job")
        out.append(entry)
    return out
