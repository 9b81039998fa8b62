"""`check_job`: everything a job needs that can be checked in seconds, checked before any scene
is made or any NeRF fitted (which takes minutes), so that a bad setting fails at once.
"""
from __future__ import annotations

from pathlib import Path

from nsf.errors import JobError
from nsf.job.common import run_dir
from nsf.job.scenes import check_scene, parse_entries
from nsf.jobconfig import JobConfig


def check_device(key: str, name: str, here: bool) -> None:
    """JobError unless `name` is ``auto`` or a torch device; with `here`, one this machine has
    (a Ray job's workers and learner may run on other machines: only the name is checked)."""
    import torch
    if name == "auto":
        return
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise JobError(f"{key} {name!r} is not a device: use auto, cpu, cuda or cuda:N") from None
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if here and device.type == "cuda" and (device.index or 0) >= count:
        raise JobError(f"{key} {name!r}: this machine has {count} CUDA device(s); use {key}=auto or cpu")


def check_job(config: JobConfig, workspace: str | Path, resume: bool) -> None:
    """Raise the first problem of the job (JobError, BufferError or LearnerError, one line each):
    the buffer location (a new folder or a matching store; nothing is created), every scene entry,
    the learner's model preset and crop, the devices (on this machine in local mode), and a run
    folder that already holds checkpoints without `resume`."""
    from buffer import BufferError, Store
    from learner.errors import LearnerError
    from learner.train import check_model, check_run_folder
    try:
        Store.check(config.buffer)
    except BufferError as e:
        raise BufferError(f"buffer.url: {e}") from None
    for entry in parse_entries(config.scenes):
        check_scene(entry, workspace, config)
    try:
        check_model(config.learner)
    except LearnerError as e:
        raise LearnerError(f"learner: {e}") from None
    here = config.runtime.mode == "local"
    check_device("workers.device", config.workers.device, here)
    check_device("learner.device", config.learner.device, here)
    check_run_folder(run_dir(config, workspace), resume)
