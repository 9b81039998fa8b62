"""The one device rule (common.device.resolve_device): "auto" is CUDA when torch sees it, else the
CPU; a name torch does not know, or a CUDA device this machine lacks, is a one-line UserError."""
from __future__ import annotations

import pytest
import torch

from common.device import resolve_device
from common.errors import UserError


def test_auto_is_cuda_when_present_else_cpu():
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == "cpu"


def test_a_name_that_is_not_a_device_is_refused_anywhere():
    for here in (True, False):
        with pytest.raises(UserError, match="'gpu' is not a device: use auto, cpu, cuda or cuda:N"):
            resolve_device("gpu", here=here)


def test_a_missing_cuda_device_is_refused_here_only():
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    with pytest.raises(UserError, match=f"this machine has {count} CUDA device"):
        resolve_device(f"cuda:{count}")
    assert resolve_device(f"cuda:{count}", here=False) == f"cuda:{count}"   # used on another machine
    assert resolve_device("auto", here=False) == "auto"                    # resolved where it runs
