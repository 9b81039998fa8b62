"""What `--model` of nsf eval / predict / export accepts: a checkpoint file, a run folder (or its
checkpoints/ folder), or the name of a run under WORKSPACE/runs/ -> one checkpoint file.
"""
from __future__ import annotations

import sys
from pathlib import Path

from learner.errors import LearnerError

MODEL_HELP = ("checkpoint: a .pt file, a run folder (its newest intact checkpoint) or a run name "
              "under WORKSPACE/runs/")


def resolve_model(value: str | Path, workspace: str | Path) -> Path:
    """The checkpoint `value` names, tried in this order: the file itself; the newest intact
    checkpoint of the run folder `value` (its checkpoints/, or `value` itself when it holds the
    step files); the same for the run WORKSPACE/runs/VALUE when `value` is a plain name. Newer
    damaged checkpoints are skipped with a one-line warning on stderr (and left in place).
    LearnerError listing what was tried when nothing matches."""
    from learner.checkpoints import CHECKPOINT_GLOB, checkpoint_files, newest_intact_checkpoint
    value = Path(value)
    if value.is_file():
        return value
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
    tried = [f"{value} as a file"] + [str(folder / CHECKPOINT_GLOB) for run in runs
                                      for folder in (run / "checkpoints", run)]
    raise LearnerError(f"--model {value}: no checkpoint found (tried {', '.join(tried)}); pass a .pt file, "
                       f"a run folder or a run name under {Path(workspace) / 'runs'}")
