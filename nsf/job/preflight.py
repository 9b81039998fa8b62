"""`check_job`: everything a job needs that can be checked in seconds, checked before any scene
is made or any NeRF fitted (which takes minutes), so that a bad setting fails at once.
"""
from __future__ import annotations

from pathlib import Path

from common.device import resolve_device
from common.errors import UserError
from nsf.errors import JobError
from nsf.job.driver import run_location
from nsf.job.run_folder import RunFolder
from nsf.job.scenes import check_scene, parse_entries
from nsf.jobconfig import JobConfig


def check_job(config: JobConfig, workspace: str | Path, resume: bool) -> None:
    """Raise the first problem of the job (JobError, BufferError or LearnerError, one line each):
    the buffer location (a new folder or a matching store; nothing is created), every scene entry,
    the learner's model preset and crop, the devices (on this machine in local mode), and a run
    folder that already holds checkpoints without `resume`."""
    from buffer import BufferError, Store
    from learner.errors import LearnerError
    from learner.train import check_model
    try:
        Store.check(config.buffer)
    except BufferError as e:
        raise BufferError(f"buffer.url: {e}") from None
    for entry in parse_entries(config.scene_entries()):
        check_scene(entry, workspace, config)
    try:
        check_model(config.learner)
    except LearnerError as e:
        raise LearnerError(f"learner: {e}") from None
    here = config.runtime.mode == "local"
    for key, device in (("workers.device", config.workers.device), ("learner.device", config.learner.device)):
        try:
            resolve_device(device, here)
        except UserError as e:
            raise JobError(f"{key}: {e}") from None
    RunFolder(run_location(config, workspace), config.buffer.storage_options or None).check_new(resume)
