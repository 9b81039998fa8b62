"""``--backend onnx``: run a checkpoint as ONNX graphs on ONNX Runtime's CPU provider.

On one CPU thread ONNX Runtime runs a graph exported for one input size about twice as fast as
PyTorch runs the tiny RAFT-Stereo; a graph with free height and width ran no faster than PyTorch
(its shape arithmetic stays in the graph and blocks ONNX Runtime's fusions: benchmarks/README.md,
"Inference speed"). So one graph is exported per checkpoint (its file's SHA-256: a checkpoint
rewritten in place gets new exports), number of GRU iterations and padded input size (pairs are
padded to a multiple of 32, as for PyTorch, by ``learner.evaluate.padded_predictor``), verified
against PyTorch by :func:`learner.export.export_model`, and cached as
``$XDG_CACHE_HOME/nsf/onnx/<sha256[:16]>-<iters>it-<W>x<H>-opset<N>.onnx`` (``~/.cache``
without ``XDG_CACHE_HOME``): the first pair of a new size pays the export (tracing and two
verification runs), later pairs and runs of that size load the file.
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from learner.export import ONNX_OPSET, export_model, onnx_session


def cache_dir() -> Path:
    """Where exported graphs are kept: ``$XDG_CACHE_HOME/nsf/onnx`` (default ``~/.cache``)."""
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "nsf" / "onnx"


def cached_graph_path(checkpoint: str | Path, iters: int, height: int, width: int) -> Path:
    """The cache file of ``checkpoint``'s graph for ``iters`` GRU iterations and [1,3,height,width]
    inputs (exported or not)."""
    digest = hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()[:16]
    return cache_dir() / f"{digest}-{iters}it-{width}x{height}-opset{ONNX_OPSET}.onnx"


def exported_graph(model: nn.Module, checkpoint: str | Path, iters: int, height: int, width: int) -> Path:
    """The cached graph of ``checkpoint`` (whose network ``model`` is) for that size, exported
    first when missing (written under a temporary name and renamed once verified, so concurrent
    runs and interrupted exports never leave a partial file)."""
    path = cached_graph_path(checkpoint, iters, height, width)
    if not path.is_file():
        export_model(model, "onnx", path, height, width, iters=iters)
    return path


def onnx_network(model: nn.Module, checkpoint: str | Path, iters: int,
                 threads: int | None = None) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """(left, right) [1,3,H,W] 0..255 -> disparity [1,1,H,W] by ``checkpoint``'s graph for H x W
    (:func:`exported_graph`, one ONNX Runtime session per size, kept) with ``threads`` intra-op
    threads (None: torch's current count, which ``--threads`` sets)."""
    sessions: dict[tuple[int, int], Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {}

    def network(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        height, width = left.shape[-2:]
        if (height, width) not in sessions:
            sessions[height, width] = onnx_session(exported_graph(model, checkpoint, iters, height, width), threads)
        return sessions[height, width](left, right)
    return network
