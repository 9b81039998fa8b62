"""Held-out PSNR of a NeRF, within a time budget when given one.

Without a budget every pixel of the held-out views is rendered in order (pixel-centre rays,
as images are rendered). With one, a probe of `PROBE_RAYS` random pixels measures the render
rate: when all pixels fit in `SAFETY` of the time left they are all rendered in a random order,
otherwise a uniform random sample of pixels (with replacement, fixed seed; the probe's pixels
count in it) of the size that fits, drawn in chunks that double from the probe's size, each
chunk's rate re-planning the size. So a pass the budget or a stop cuts short is still a
uniform sample. The PSNR is over the pixels evaluated (null when an in-order pass was cut
short, which would not be representative); the result says which and how many:

    {"views": [int], "pixels_total": int, "pixels_planned": int, "pixels_evaluated": int,
     "sampled": bool (planned < total), "random": bool (pixels in random order),
     "seconds_available": float|null, "seconds_planned": float|null (when the last plan expected
     to end), "seconds": float,
     "psnr": float|null (dB), "psnr_exposure_matched": float|null (dB), "stopped":
     null|"interrupted"|"out of time"}

psnr_exposure_matched is the PSNR after matching each held-out photo's exposure: per view and
colour channel the gain and bias that map the rendered colours best onto the photo's (least
squares over the pixels evaluated). A fit with fit.exposure renders at its training images'
average exposure, which a held-out photo need not share; without it, the field's
view-dependent colour may have learnt the exposures of the held-out views' neighbours. Matched,
both are judged on what the field can know of a photo it never saw: its content, not its
exposure.
"""
from __future__ import annotations

import math
import time

import torch

from factory.nerf.views import RayBatches
from factory.nerf.volume_render import march_rays

PROBE_RAYS = 64     # small: with a slow renderer the probe alone must not use up the budget
SAFETY = 0.8        # share of the time left that the planned pixels may take at the measured rate


def psnr(mse: float) -> float:
    return -10 * math.log10(max(mse, 1e-12))


@torch.no_grad()
def heldout_psnr(model, views: RayBatches, ids: list[int], seconds: float | None = None,
                 progress: bool = False, stop=None, seed: int = 0) -> dict:
    """PSNR of `model` on the held-out `views` (the images of scene frames `ids`) in at most
    about `seconds` (None: all pixels, however long). `stop` (an Event, optional) ends it
    early between chunks of rays."""
    from common.progress import Progress
    start = time.monotonic()
    dev = views.pixels.device
    gen = torch.Generator(device=dev).manual_seed(seed)
    chunk = model.config.render.chunk
    was_training = model.training
    model.eval()

    # per held-out view and channel: count, sum of render p, photo y, p^2, p y, y^2 (float64)
    moments = torch.zeros(6, len(ids), 3, dtype=torch.float64, device=dev)

    def squared_error(index: torch.Tensor) -> float:
        o, d, rgb, image = views.at(index)
        p, y = march_rays(model, o, d, model.near, model.far)["rgb"].double(), rgb.double()    # [n,3]
        for k, term in enumerate((torch.ones_like(p), p, y, p * p, p * y, y * y)):
            moments[k].index_add_(0, image, term)
        return float(((p - y) ** 2).sum())

    def random_pixels(n: int) -> torch.Tensor:
        return torch.randint(views.total, (n,), device=dev, generator=gen)

    planned, sampled, seconds_planned = views.total, False, None
    order = torch.arange(views.total, device=dev)                     # pixels by index; None: drawn
    err, count, size = 0.0, 0, chunk
    if seconds is not None:
        probe = random_pixels(min(PROBE_RAYS, views.total))
        probe_err = squared_error(probe)
        took = time.monotonic() - start
        rate = len(probe) / max(took, 1e-6)                           # pixels per second
        fitting = int(rate * max(seconds - took, 0.0) * SAFETY)
        if fitting < views.total:                                      # keep the probe as part of a sample
            sampled, planned, order = True, len(probe) + fitting, None
            err, count, size = probe_err, len(probe), len(probe)
        else:
            order = torch.randperm(views.total, device=dev, generator=gen)
        seconds_planned = round(took + (planned - count) / rate, 3)
    bar = Progress("held-out PSNR", planned, "px", initial=count, scale=True, enabled=progress)
    stopped = None
    while count < planned:
        if stop is not None and stop.is_set():
            stopped = "interrupted"
            break
        if seconds is not None and time.monotonic() - start >= seconds:
            stopped = "out of time"
            break
        size = min(chunk, 2 * size) if sampled else size
        n = min(size, planned - count)
        began = time.monotonic()
        err += squared_error(random_pixels(n) if order is None else order[count:count + n])
        count += n
        if sampled:                                                    # re-plan at this chunk's rate
            now = time.monotonic()
            fitting = int(n / max(now - began, 1e-6) * max(seconds - (now - start), 0.0) * SAFETY)
            planned = min(views.total, count + fitting)
            if planned > count:                                        # the plan: within the time given
                seconds_planned = round(now - start + (planned - count) * (now - began) / n, 3)
        bar.update(n, total=planned)
    bar.close()
    model.train(was_training)
    representative = count and (seconds is not None or count == views.total)
    return {"views": list(ids), "pixels_total": views.total, "pixels_planned": planned, "pixels_evaluated": count,
            "sampled": sampled, "random": seconds is not None,
            "seconds_available": None if seconds is None else round(seconds, 3),
            "seconds_planned": seconds_planned, "seconds": round(time.monotonic() - start, 3),
            "psnr": round(psnr(err / (3 * count)), 3) if representative else None,
            "psnr_exposure_matched": round(psnr(matched_error(moments) / (3 * count)), 3) if representative else None,
            "stopped": stopped}


def matched_error(moments: torch.Tensor) -> float:
    """Sum of squared errors left after the least-squares gain and bias per (view, channel) of
    the moments [6,V,C] (count, sum p, sum y, sum p^2, sum p y, sum y^2): the residual of the
    regression of y on p, var_y - cov_py^2 / var_p (var_y alone where p is constant)."""
    n, sp, sy, spp, spy, syy = moments
    n = n.clamp_min(1)
    var_p, cov, var_y = spp - sp * sp / n, spy - sp * sy / n, syy - sy * sy / n
    explained = torch.where(var_p > 1e-12, cov * cov / var_p.clamp_min(1e-12), torch.zeros_like(var_p))
    return float((var_y - explained).clamp_min(0).sum())


def describe(result: dict) -> str:
    """'on 3 views (all 571,536 pixels)' or the sample's size and why, for the printed line."""
    views = f"{len(result['views'])} view{'s' if len(result['views']) != 1 else ''}"
    total, done = result["pixels_total"], result["pixels_evaluated"]
    if done == total and not result["sampled"]:
        what = f"all {total:,} pixels"
    elif result["sampled"]:
        what = f"a random sample of {done:,} of their {total:,} pixels, to fit the time budget"
    elif result["random"]:
        what = f"a random {done:,} of their {total:,} pixels"
    else:
        what = f"the first {done:,} of their {total:,} pixels"
    if result["stopped"]:
        what += f"; {result['stopped']} before the {result['pixels_planned']:,} planned"
    return f"on {views} ({what})"
