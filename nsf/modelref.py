"""What `--model` of nsf eval / predict / export accepts: a checkpoint file, the name of a shipped
model (models/NAME.pt in this repository, e.g. ns-tiny; models/README.md is their card), a run
folder (or its checkpoints/ folder), or the name of a run under WORKSPACE/runs/ -> one checkpoint file.
"""
from __future__ import annotations

import sys
from pathlib import Path

from common.remote import is_url
from learner.errors import LearnerError

MODEL_HELP = ("checkpoint: a .pt file, a shipped model's name (ns-tiny), a run folder (its newest intact "
              "checkpoint), a run name under WORKSPACE/runs/, or a run's URL (s3://.../runs/NAME)")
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


def resolve_model(value: str | Path, workspace: str | Path, storage_options: dict | None = None) -> Path:
    """The checkpoint `value` names, tried in this order: an fsspec URL (``s3://.../runs/NAME``:
    the run's newest checkpoint that loads, or a .pt object, fetched into a local cache;
    `storage_options` open its filesystem); the file itself; the shipped model of
    that name (SHIPPED/VALUE.pt); the newest intact
    checkpoint of the run folder `value` (its checkpoints/, or `value` itself when it holds the
    step files); the same for the run WORKSPACE/runs/VALUE when `value` is a plain name. Newer
    damaged checkpoints are skipped with a one-line warning on stderr (and left in place).
    LearnerError listing what was tried when nothing matches."""
    from learner.checkpoint_folder import CHECKPOINT_GLOB, checkpoint_files, newest_intact_checkpoint
    if is_url(value):
        from nsf.job.run_folder import fetch_checkpoint
        try:
            found = fetch_checkpoint(str(value), storage_options)
        except (OSError, ValueError) as e:
            raise LearnerError(f"--model {value}: cannot read it ({type(e).__name__}: {e}); check the URL and "
                               f"--storage-option endpoint_url/key/secret (or the AWS_* variables)") from None
        if found is None:
            raise LearnerError(f"--model {value}: no checkpoint there loads; pass a run folder URL "
                               f"(.../runs/NAME) or a .pt object")
        return found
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
