"""What `--model` of nsf eval / predict / export accepts: a checkpoint file, the name of a shipped
model (models/NAME.pt in this repository, e.g. ns-tiny; models/README.md is their card), a run
folder (or its checkpoints/ folder), or the name of a run under WORKSPACE/runs/ -> one checkpoint file.
"""
from __future__ import annotations

import sys
from pathlib import Path

from learner.errors import LearnerError

MODEL_HELP = ("checkpoint: a .pt file, a shipped model's name (ns-tiny), a run folder (its newest intact "
              "checkpoint) or a run name under WORKSPACE/runs/")
SHIPPED = Path(__file__).resolve().parents[1] / "models"      # the shipped models, weights only
SHIPPED_MODEL = "ns-tiny"       # the one the demo's report compares with (a row when the file is there)
SHIPPED_LABEL = f"{SHIPPED_MODEL} (shipped)"


def shipped_models() -> list[str]:
    """Names of the models shipped in SHIPPED (file stems)."""
    return sorted(p.stem for p in SHIPPED.glob("*.pt"))


def model_arg(path: Path) -> str:
    """The shortest `--model` value naming `path` from its own folder: a shipped model's name,
    else the file name."""
    return path.stem if path.parent == SHIPPED else path.name


def resolve_model(value: str | Path, workspace: str | Path) -> Path:
    """The checkpoint `value` names, tried in this order: the file itself; the shipped model of
    that name (SHIPPED/VALUE.pt); the newest intact
    checkpoint of the run folder `value` (its checkpoints/, or `value` itself when it holds the
    step files); the same for the run WORKSPACE/runs/VALUE when `value` is a plain name. Newer
    damaged checkpoints are skipped with a one-line warning on stderr (and left in place).
    LearnerError listing what was tried when nothing matches."""
    from learner.checkpoint_folder import CHECKPOINT_GLOB, checkpoint_files, newest_intact_checkpoint
    value = Path(value)
    if value.is_file():
        return value
    if len(value.parts) == 1 and (SHIPPED / f"{value}.pt").is_file():
        return SHIPPED / f"{value}.pt"
    runs = [value] + ([Path(workspace) / "runs" / value] if len(value.parts) == 1 else [])
    for run in runs:
        for folder in (run / "checkpoints", run):
            if not checkpoint_files(folder):
                continue
            found = newest_intact_checkpoint(folder)
            if found.path is None:
                names = ", ".join(p.name for p in found.damaged)
                raise LearnerError(f"--model {value}: no checkpoint in {folder} loads ({names} damaged); "
                                   f"pass another run or checkpoint")
            for path in found.damaged:
                print(f"warning: checkpoint {path} is damaged (it does not load); using {found.path.name}",
                      file=sys.stderr, flush=True)
            return found.path
    tried = [f"{value} as a file", f"shipped models {shipped_models()}"] + [str(folder / CHECKPOINT_GLOB) for run in runs
                                      for folder in (run / "checkpoints", run)]
    raise LearnerError(f"--model {value}: no checkpoint found (tried {', '.join(tried)}); pass a .pt file, "
                       f"a shipped model's name, a run folder or a run name under {Path(workspace) / 'runs'}")
