"""Evaluation on real stereo sets: predictors, the result dict (its JSON schema below) and tables.

A predictor is ``predict_fn(left_u8, right_u8, ndisp) -> float32 [h,w]`` disparity in pixels
of its own output width (``ndisp``: calibrated search range or None). ``evaluate`` returns

    {"dataset": str, "method": str, "n_images": int, "threshold": float, "scale": float | "auto",
     "all": {"epe", "bad1", "bad2", "bad3", "bad4", "bad_tau", "d1"}, "noc": {...} | None,
     "per_image": [{"name", "scale": float, "all": {...}, "noc": {...} | None}], "seconds_per_image": float}

bad values in percent; the means are over images. ``noc`` is None for an image without a
non-occluded mask, and at the top level when no image has one. ``scale``: the factor the
predictor's inputs were resized by (:func:`at_scale`), or ``"auto"`` when a
:class:`learner.autoscale.AutoScale` rule chose it per pair; each image's ``scale`` is the factor
it was seen at. The metrics are always at the GT's size. ``seconds_per_image`` includes the
choice of the scale (a coarse SGBM pass).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from rich import box
from rich.table import Table

from common.device import resolve_device
from common.progress import Progress
from learner.autoscale import AUTO, AutoScale
from learner.datasets import StereoSample
from learner.errors import LearnerError
from learner.metrics import image_metrics, match_size, mean_metrics
from learner.sgbm import sgbm_disparity

PredictFn = Callable[[np.ndarray, np.ndarray, "int | None"], np.ndarray]
PAD_MULTIPLE = 32
RESULT_KEYS = ("dataset", "method", "n_images", "threshold", "all", "noc", "per_image", "seconds_per_image")


def sgbm_predictor(lr_check: bool = True) -> PredictFn:
    """SGBM with left-right check and row-wise hole filling (dense, for evaluation)."""
    def predict(left: np.ndarray, right: np.ndarray, ndisp: int | None = None) -> np.ndarray:
        return sgbm_disparity(left, right, ndisp, lr_check=lr_check, fill_holes=True)
    return predict


def zero_predictor() -> PredictFn:
    """Disparity 0 everywhere: the floor any method must beat."""
    def predict(left: np.ndarray, right: np.ndarray, ndisp: int | None = None) -> np.ndarray:
        return np.zeros(left.shape[:2], dtype=np.float32)
    return predict


def pad_to_multiple(images: torch.Tensor, multiple: int = PAD_MULTIPLE) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
    """Replicate-pad [B,C,H,W] so H and W are multiples; returns (padded, (left, right, top, bottom))."""
    h, w = images.shape[-2:]
    pad_h, pad_w = -h % multiple, -w % multiple
    pads = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)
    return F.pad(images, pads, mode="replicate"), pads


NetworkFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # left, right [1,3,H,W] 0..255 -> [1,1,H,W]


def padded_predictor(network: NetworkFn, device: str | torch.device = "cpu") -> PredictFn:
    """A predictor from a network function: both images padded to a multiple of 32 (replicated
    identically, so disparities are unchanged by the padding), the network run once, unpadded."""
    device = torch.device(device)

    def predict(left: np.ndarray, right: np.ndarray, ndisp: int | None = None) -> np.ndarray:
        pair = torch.from_numpy(np.stack([left, right])).to(device)  # [2,H,W,3] uint8
        pair = pair.permute(0, 3, 1, 2).float()  # [2,3,H,W] 0..255
        padded, (pl, pr, pt, pb) = pad_to_multiple(pair)
        disparity = network(padded[0:1], padded[1:2])  # [1,1,Hp,Wp]
        hp, wp = disparity.shape[-2:]
        disparity = disparity[0, 0, pt:hp - pb, pl:wp - pr]  # [H,W]
        return disparity.float().cpu().numpy()
    return predict


def model_predictor(model: torch.nn.Module, iters: int = 32, device: str | torch.device = "cpu") -> PredictFn:
    """Run a stereo network on one pair (:func:`padded_predictor`): no_grad, autocast on CUDA."""
    device = torch.device(device)
    model = model.to(device).eval()

    def network(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        with torch.no_grad(), torch.autocast(device.type, enabled=device.type == "cuda"):
            return model(left, right, iters=iters)[-1]
    return padded_predictor(network, device)


Scale = float | AutoScale  # a fixed input factor, or the rule that picks one per pair


def _check_scale(scale: Scale) -> None:
    if not isinstance(scale, AutoScale) and not 0 < scale < float("inf"):
        raise LearnerError(f"scale {scale:g}: must be a positive factor (0.5 = half size)")


def predict_resized(predict: PredictFn, scale: Scale, left: np.ndarray, right: np.ndarray,
                    ndisp: int | None = None) -> tuple[np.ndarray, float]:
    """(disparity at the pair's size, the factor used): ``predict`` sees both images resized by
    ``scale`` (an :class:`AutoScale` rule picks the factor for this pair; area filter, at least
    32 px a side; ``ndisp`` scaled alike), and its disparity is resized back by the metrics' rule
    (:func:`learner.metrics.match_size`: values times W / w)."""
    _check_scale(scale)
    factor = scale.choose(left, right) if isinstance(scale, AutoScale) else float(scale)
    if factor == 1.0:
        return predict(left, right, ndisp), factor
    height, width = left.shape[:2]
    size = (max(32, round(width * factor)), max(32, round(height * factor)))  # cv2 (width, height)
    small = [cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in (left, right)]
    pred = predict(small[0], small[1], None if ndisp is None else max(16, round(ndisp * size[0] / width)))
    return match_size(pred, (height, width)), factor


def at_scale(predict: PredictFn, scale: Scale) -> PredictFn:
    """``predict`` at ``scale`` (:func:`predict_resized`), as a predictor."""
    _check_scale(scale)

    def predict_scaled(left: np.ndarray, right: np.ndarray, ndisp: int | None = None) -> np.ndarray:
        return predict_resized(predict, scale, left, right, ndisp)[0]
    return predict_scaled


def evaluate(predict_fn: PredictFn, samples: Iterable[StereoSample], threshold: float = 2.0,
             name: str = "", method: str = "", progress: bool = False, scale: Scale = 1.0) -> dict:
    """Per-image and mean metrics of ``predict_fn`` on ``samples`` (the JSON schema above), its
    inputs resized by ``scale`` (:func:`predict_resized`)."""
    samples = list(samples)
    if not samples:
        raise LearnerError(f"dataset {name or '?'} has no images to evaluate")
    _check_scale(scale)
    per_image, seconds = [], 0.0
    for sample in Progress(f"eval {method}", len(samples), "img", enabled=progress).iterate(samples):
        start = time.perf_counter()
        pred, factor = predict_resized(predict_fn, scale, sample.left, sample.right, sample.ndisp)
        seconds += time.perf_counter() - start
        per_image.append({"name": sample.name, "scale": factor,
                          **image_metrics(pred, sample.gt, sample.noc, threshold)})
    return {"dataset": name, "method": method, "n_images": len(per_image), "threshold": float(threshold),
            "scale": AUTO if isinstance(scale, AutoScale) else float(scale),
            "all": mean_metrics([m["all"] for m in per_image]),
            "noc": mean_metrics([m["noc"] for m in per_image]),
            "per_image": per_image, "seconds_per_image": seconds / len(per_image)}


def load_result(path: str | Path) -> dict:
    """Read an ``nsf eval --json`` file, checking the schema's top-level keys."""
    path = Path(path)
    if not path.is_file():
        raise LearnerError(f"{path}: evaluation JSON not found")
    try:
        result = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        where = f"line {e.lineno}: {e.msg}" if isinstance(e, json.JSONDecodeError) else "not text"
        raise LearnerError(f"{path}: not JSON ({where}); pass files written by nsf eval --json") from None
    missing = [k for k in RESULT_KEYS if not isinstance(result, dict) or k not in result]
    if missing:
        raise LearnerError(f"{path}: not an nsf eval result (missing {', '.join(missing)})")
    return result


def _scale_text(result: dict) -> str:
    """How the evaluated method saw the images."""
    if result["scale"] == AUTO:
        factors = sorted({row["scale"] for row in result["per_image"]})
        seen = f"{factors[0]:g}x" if len(factors) == 1 else f"{factors[0]:g}-{factors[-1]:g}x"
        return f"inputs at auto scale ({seen}), scored at full size"
    return "inputs at full size" if result["scale"] == 1.0 else f"inputs at {result['scale']:g}x, scored at full size"


def _scale_cell(scale: float | str | None) -> str:
    return "-" if scale is None else scale if isinstance(scale, str) else f"{scale:g}"


def _cell(figures: dict | None, key: str) -> str:
    return "-" if figures is None or key not in figures else f"{figures[key]:.2f}"


def _columns(tau: float) -> list[tuple[str, str, str]]:
    """(region, metric key, header) of the tables; a separate >tau column only for odd tau."""
    columns = [("all", "epe", "EPE"), ("all", "bad1", ">1px"), ("all", "bad2", ">2px"),
               ("all", "bad3", ">3px")]
    if tau not in (1.0, 2.0, 3.0):
        columns.append(("all", "bad_tau", f">{tau:g}px"))
    return columns + [("all", "d1", "D1"), ("noc", "epe", "Noc EPE"),
                      ("noc", "bad_tau", f"Noc >{tau:g}"), ("noc", "d1", "Noc D1")]


def result_table(result: dict) -> Table:
    """Per-image rows and a bold mean row for one evaluation result (Noc '-' where unknown)."""
    columns = _columns(result["threshold"])
    table = Table(title=f"{result['method']} on {result['dataset']} ({_scale_text(result)}; "
                        f"{result['seconds_per_image']:.2f} s/img; bad in %, EPE in px)", box=box.SIMPLE)
    table.add_column("image", no_wrap=True, max_width=18)
    table.add_column("scale", justify="right", no_wrap=True)
    for _, _, header in columns:
        table.add_column(header.replace(" ", "\n"), justify="right", no_wrap=True)
    for row in result["per_image"]:
        table.add_row(row["name"], _scale_cell(row.get("scale")), *[_cell(row[r], k) for r, k, _ in columns])
    table.add_row(f"mean of {result['n_images']}", _scale_cell(result.get("scale")),
                  *[_cell(result[r], k) for r, k, _ in columns], style="bold")
    return table


def compare_table(results: list[dict], labels: list[str]) -> Table:
    """Results side by side (one column each, means over images); the best of each row in bold.

    The rows follow the first result's threshold; a result with another threshold shows its
    own >tau value in the same row (its tau is listed in the header rows).
    """
    table = Table(title="comparison (means over images; bad in %, EPE in px; lower is better)")
    table.add_column("", no_wrap=True)
    for label in labels:
        table.add_column(label, justify="right")
    for header, key in (("method", "method"), ("dataset", "dataset"), ("images", "n_images"),
                        ("tau px", "threshold")):
        table.add_row(header, *[f"{r[key]:g}" if isinstance(r[key], float) else str(r[key]) for r in results])
    table.add_row("input scale", *[_scale_cell(r.get("scale")) for r in results])
    for region, key, header in _columns(results[0]["threshold"]):
        values = [None if r[region] is None else r[region].get(key) for r in results]
        known = [v for v in values if v is not None]
        best = min(known) if len(known) > 1 else None
        table.add_row(header, *["-" if v is None else f"[bold]{v:.2f}[/bold]" if v == best else f"{v:.2f}"
                                for v in values])
    table.add_row("s/img", *[f"{r['seconds_per_image']:.2f}" for r in results])
    return table

METHODS = {"sgbm": sgbm_predictor, "zero": zero_predictor}


BACKENDS = ("torch", "onnx")


def make_predictor(model_path: str | Path | None = None, method: str | None = None,
                   iters: int | None = None, device: str = "auto", backend: str = "torch") -> tuple[PredictFn, str]:
    """(predict_fn, label) from a checkpoint or a classical method name; exactly one is given.

    ``iters`` None uses the checkpoint's model config's test iterations. ``backend`` runs a
    checkpoint in PyTorch on ``device``, or (``onnx``) as an ONNX graph on ONNX Runtime's CPU
    provider (:mod:`learner.onnx_backend`: exported and cached once per checkpoint and iterations).
    """
    if backend not in BACKENDS:
        raise LearnerError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if (model_path is None) == (method is None):
        raise LearnerError("give exactly one of --model CKPT or --method "
                           f"{'|'.join(METHODS)}")
    if method is not None:
        if method not in METHODS:
            raise LearnerError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
        if backend != "torch":
            raise LearnerError(f"--backend {backend}: runs a network (--model); --method {method} has no backend, "
                               "drop --backend")
        return METHODS[method](), method
    from learner.models import load_checkpoint
    device = resolve_device(device) if backend == "torch" else _onnx_device(device)
    model, _ = load_checkpoint(model_path, device=device)
    steps = iters if iters is not None else model.config.test_iters
    from learner.checkpoint_folder import checkpoint_label
    label = f"{checkpoint_label(model_path)} ({model.config_name or 'custom'}, {steps} iters"
    if backend == "onnx":
        from learner.onnx_backend import onnx_network
        return padded_predictor(onnx_network(model, model_path, steps)), f"{label}, onnx)"
    return model_predictor(model, iters=steps, device=device), f"{label})"


def _onnx_device(device: str) -> str:
    """The ONNX backend runs on the CPU: ``auto`` and ``cpu`` are taken, any other device refused."""
    if device not in ("auto", "cpu"):
        raise LearnerError(f"--device {device}: the onnx backend runs on the CPU (ONNX Runtime's CPU provider); "
                           "drop --device or use --backend torch")
    return "cpu"
