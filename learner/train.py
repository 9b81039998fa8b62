"""The learner: draws triplet batches, augments them, trains a stereo network with the NS loss.

``Learner(config, source, run_dir)`` is a plain object (``nsf`` wraps it as a Ray actor). The
source is anything with ``next_batch(timeout) -> dict`` (the buffer's Reader, which prefetches
on a background thread so a step does not wait on storage) and optionally ``stats() -> dict``.

Run folder: ``checkpoints/step_NNNNNNN.pt`` (model + optimizer + scheduler + step + every RNG
state, all ``torch.load(weights_only=True)``-loadable; the scheduler is rebuilt at the step on
resume, its lr being a function of the step; under a time budget the lr is a function of the
step and the training seconds, which the checkpoint keeps), ``metrics.csv`` and ``validation.csv``
(one row per logged step), ``tb/`` (TensorBoard: every figure, buffer stats and a picture of
input / label disparity / prediction).
"""
from __future__ import annotations

import csv
import dataclasses
import math
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from common.config import to_dict
from common.device import resolve_device
from learner.augment import TripletAugmenter, Views
from learner.checkpoints import checkpoint_files, checkpoint_name, newest_intact_checkpoint
from learner.config import TrainConfig
from learner.errors import LearnerError
from learner.losses import ns_loss
from learner.models import PRESETS, build_model, save_checkpoint

SCHEDULE_TAIL = 100      # OneCycle runs this many steps past the end (the lr never reaches 0)
ONE_CYCLE_DIV = 25.0     # the one-cycle starts at max lr / this
ONE_CYCLE_FINAL_DIV = 1e4  # and ends at its start lr / this


def one_cycle_lr(progress: float, max_lr: float, pct_start: float) -> float:
    """The one-cycle lr at `progress` (fraction of the run, clamped to [0, 1]): linear warm-up from
    max_lr / ONE_CYCLE_DIV to max_lr over the first pct_start, then linear anneal to
    max_lr / ONE_CYCLE_DIV / ONE_CYCLE_FINAL_DIV at 1 (OneCycleLR's linear shape, by progress)."""
    progress = min(max(progress, 0.0), 1.0)
    start = max_lr / ONE_CYCLE_DIV
    if progress <= pct_start:
        return start + (max_lr - start) * progress / pct_start
    end = start / ONE_CYCLE_FINAL_DIV
    return max_lr + (end - max_lr) * (progress - pct_start) / (1.0 - pct_start)


# -- RNG states as plain values (weights_only checkpoints) ------------------------------------

def rng_state(augmenter: TripletAugmenter) -> dict:
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, py_state, gauss_next = random.getstate()
    state = {"torch": torch.get_rng_state(), "augment": augmenter.get_state(),
             "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                       "has_gauss": int(has_gauss), "cached": float(cached)},
             "python": {"version": version, "state": list(py_state), "gauss_next": gauss_next}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict, augmenter: TripletAugmenter) -> None:
    torch.set_rng_state(state["torch"])
    augmenter.set_state(state["augment"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# -- logging -------------------------------------------------------------------------------------

class _CsvLog:
    """Rows of figures in a CSV; columns fixed by the first row. On resume, rows after the resumed
    step are dropped so the file matches the restored run."""

    def __init__(self, path: Path, resume_step: int | None):
        self.path = path
        self.columns: list[str] | None = None
        if path.exists() and resume_step is not None:
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))
            if rows:
                self.columns = list(rows[0])
                kept = [r for r in rows if int(r["step"]) <= resume_step]
                self._write(kept, mode="w")

    def _write(self, rows: list[dict], mode: str) -> None:
        with self.path.open(mode, newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
            if mode == "w":
                writer.writeheader()
            writer.writerows(rows)

    def append(self, step: int, figures: dict) -> None:
        row = {"step": step, **figures}
        if self.columns is None:
            self.columns = list(row)
            self._write([row], mode="w")
        else:
            self._write([row], mode="a")


def _numeric(stats: dict, prefix: str = "buffer/") -> dict[str, float]:
    """Numbers of a (nested) stats dict flattened to "buffer/a/b" keys."""
    out = {}
    for key, value in stats.items():
        if isinstance(value, bool):
            value = float(value)
        if isinstance(value, (int, float)) and math.isfinite(value):
            out[f"{prefix}{key}"] = float(value)
        elif isinstance(value, dict):
            out.update(_numeric(value, f"{prefix}{key}/"))
    return out


def _picture(views: Views, labels: torch.Tensor, prediction: torch.Tensor) -> np.ndarray:
    """uint8 [H,3W,3] of sample 0: center crop | label disparity | prediction, one colour scale."""
    from learner.visualize import colorize
    center = (views.center[0].permute(1, 2, 0).clamp(0, 1) * 255).byte().cpu().numpy()
    label = labels[0, 0].float().cpu().numpy()
    pred = prediction[0, 0].detach().float().cpu().numpy()
    good = label[np.isfinite(label) & (label > 0)]
    vmax = float(good.max()) if good.size else float(max(pred.max(), 1.0))
    label = np.where(label > 0, label, np.nan)
    return np.concatenate([center, colorize(label, 0.0, vmax), colorize(pred, 0.0, vmax)], axis=1)


class BufferSource:
    """A buffer Reader plus its coordinator: ``next_batch`` from the reader, ``stats`` from both."""

    def __init__(self, reader, coordinator):
        self.reader, self.coordinator = reader, coordinator

    def next_batch(self, timeout: float | None = None) -> dict:
        return self.reader.next_batch(timeout=timeout)

    def stats(self) -> dict:
        stats = dict(self.coordinator.stats())
        stats.pop("time", None)
        stats["reader"] = dict(self.reader.counts)
        return stats


def _build(preset: str, amp: bool, channels_last: bool) -> torch.nn.Module:
    """build_model(preset) with the run-time options its config has (RAFT-Stereo: AMP, channels-last)."""
    fields = to_dict(PRESETS[preset]) if preset in PRESETS else {}
    options = {"mixed_precision": amp, "channels_last": channels_last}
    return build_model(preset, **{k: v for k, v in options.items() if k in fields})


def check_run_folder(run_dir: str | Path, resume: bool) -> None:
    """LearnerError when `run_dir` already holds checkpoints and this is not a resume."""
    if not resume and checkpoint_files(Path(run_dir) / "checkpoints"):
        raise LearnerError(f"{run_dir} already holds checkpoints: resume it (--resume) or choose another run name")


def check_model(config: TrainConfig) -> None:
    """LearnerError unless config.model is a known preset whose stride divides config.crop.
    Builds the model on torch's meta device: no memory, no weights, a few milliseconds."""
    with torch.device("meta"):
        factor = _build(config.model, amp=False, channels_last=False).factor
    if config.crop[0] % factor or config.crop[1] % factor:
        raise LearnerError(f"train crop {list(config.crop)} (height, width) is not a multiple of {factor} "
                           f"(model {config.model}): choose a crop divisible by {factor}")


# -- the learner ---------------------------------------------------------------------------------

class Learner:
    """Trains ``config.model`` on batches from ``source``; state lives in ``run_dir``.

    resume=True continues from the newest intact checkpoint in run_dir (exactly: model, optimizer,
    scheduler, step, RNG states); newer ones that do not load are renamed to ``*.pt.damaged``
    with a warning on stderr. resume=False refuses a run_dir that already has checkpoints.
    validate: optional ``fn(model) -> dict of figures`` called every config.validate_every steps;
    by default built from config.validation with learner.datasets and learner.evaluate.
    budget_seconds: the run's training time budget (seconds of steps, from the first); the
    one-cycle then spans whichever of config.steps and the budget comes first (``budget_lr``).
    None or 0: the lr follows config.steps alone (OneCycleLR).
    """

    def __init__(self, config: TrainConfig, source, run_dir: str | Path, resume: bool = False,
                 validate: Callable[[torch.nn.Module], dict] | None = None, budget_seconds: float | None = None):
        self.config = config
        self.source = source
        self.run_dir = Path(run_dir)
        self.device = torch.device(resolve_device(config.device))
        on_cuda = self.device.type == "cuda"
        torch.manual_seed(config.seed)
        np.random.seed(config.seed)
        random.seed(config.seed)
        check_model(config)
        self.model = _build(config.model, amp=config.amp and on_cuda, channels_last=on_cuda).to(self.device)
        self.model.train()
        self.model.freeze_bn()
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=config.lr,
                                           weight_decay=config.weight_decay, eps=1e-8)
        self.steps_done = 0
        self.skipped = 0
        self.trained_seconds = 0.0        # summed step times (step_s, data waits included), kept by checkpoints
        self.budget_seconds = budget_seconds or None
        self.scheduler = self._schedule()
        self.augmenter = TripletAugmenter(config.augment, config.crop, seed=config.seed)
        self._consecutive_skips = 0
        self.checkpoint_dir = self.run_dir / "checkpoints"
        check_run_folder(self.run_dir, resume)
        latest = self._restore_newest_intact() if self.latest_checkpoint() is not None else None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        resumed = self.steps_done if latest is not None else None
        self.metrics = _CsvLog(self.run_dir / "metrics.csv", resumed)
        self.validation_log = _CsvLog(self.run_dir / "validation.csv", resumed)
        from torch.utils.tensorboard import SummaryWriter
        self.writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.steps_done + 1)
        self.validate = validate
        if self.validate is None and config.validate_every and config.validation:
            self.validate = _dataset_validator(config.validation, config.validation_iters, self.device)

    # -- checkpoints -----------------------------------------------------------------------
    def latest_checkpoint(self) -> Path | None:
        found = checkpoint_files(self.checkpoint_dir)
        return found[-1] if found else None

    def save_checkpoint(self) -> Path:
        """Write checkpoints/step_NNNNNNN.pt and drop all but the newest keep_checkpoints."""
        info = {"step": self.steps_done, "skipped": self.skipped,
                "optimizer": self.optimizer.state_dict(), "trained_seconds": self.trained_seconds,
                "scheduler": self.scheduler.state_dict() if self.scheduler is not None else {},
                "rng": rng_state(self.augmenter), "train_config": to_dict(self.config)}
        path = save_checkpoint(self.checkpoint_dir / checkpoint_name(self.steps_done), self.model, info)
        for old in checkpoint_files(self.checkpoint_dir)[:-self.config.keep_checkpoints]:
            old.unlink()
        return path

    def ensure_checkpoint(self) -> Path:
        """The newest checkpoint when it is the one of the current step, else one written now."""
        latest = self.latest_checkpoint()
        if latest is not None and latest.name == checkpoint_name(self.steps_done):
            return latest
        return self.save_checkpoint()

    def _restore_newest_intact(self) -> Path:
        """Restore the newest checkpoint that loads; set the newer, damaged ones aside (warned) -> its path."""
        found = newest_intact_checkpoint(self.checkpoint_dir)
        if found.path is None:
            names = ", ".join(p.name for p in found.damaged)
            raise LearnerError(f"cannot resume: no checkpoint in {self.checkpoint_dir} loads ({names} damaged); "
                               "move them away to start the run over")
        for path in found.damaged:
            aside = path.with_name(path.name + ".damaged")
            path.replace(aside)
            print(f"warning: checkpoint {path} is damaged (it does not load); renamed it to {aside.name} "
                  f"and resuming from {found.path.name}", file=sys.stderr, flush=True)
        self._restore(found.path, found.payload)
        return found.path

    def _restore(self, path: Path, payload: dict) -> None:
        try:
            self.model.load_state_dict(payload["state_dict"])
            info = payload["info"]
            self.optimizer.load_state_dict(info["optimizer"])
            set_rng_state(info["rng"], self.augmenter)
            self.steps_done = int(info["step"])
            self.skipped = int(info["skipped"])
            self.trained_seconds = float(info.get("trained_seconds", 0.0))  # older checkpoints: none
        except (KeyError, RuntimeError, ValueError) as e:
            reason = f"no {e} entry" if isinstance(e, KeyError) else str(e).splitlines()[0]
            raise LearnerError(f"cannot resume from {path} ({reason}): "
                               "the checkpoint is damaged or from another model/config") from None
        self.scheduler = self._schedule()

    def _schedule(self) -> torch.optim.lr_scheduler.OneCycleLR | None:
        """OneCycle over config.steps (+ a tail), positioned after steps_done steps. The lr is a
        closed-form function of the step, so a resumed run continues exactly, and a run resumed
        with more steps stretches its schedule from where it is. None under a time budget: each
        step sets ``budget_lr()`` itself."""
        if self.budget_seconds:
            return None
        cfg = self.config
        return torch.optim.lr_scheduler.OneCycleLR(
            self.optimizer, max_lr=cfg.lr, total_steps=cfg.steps + SCHEDULE_TAIL, pct_start=cfg.pct_start,
            anneal_strategy="linear", cycle_momentum=False, div_factor=ONE_CYCLE_DIV,
            final_div_factor=ONE_CYCLE_FINAL_DIV, last_epoch=self.steps_done - 1)

    def budget_lr(self) -> float:
        """The next step's lr under the time budget: the one-cycle at progress
        max(steps_done / config.steps, trained_seconds / budget_seconds)."""
        progress = max(self.steps_done / self.config.steps, self.trained_seconds / self.budget_seconds)
        return one_cycle_lr(progress, self.config.lr, self.config.pct_start)

    # -- one step --------------------------------------------------------------------------
    def _labels(self, views: Views) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(labels, confidence) [B,1,h,w] for the configured proxy, or (None, None)."""
        proxy = self.config.loss.proxy
        if proxy == "nerf":
            return views.disparity, views.ao
        if proxy in ("sgm", "sgm-triplet"):
            from learner.proxy import sgm_labels
            return sgm_labels(views.center, views.right, views.left if proxy == "sgm-triplet" else None)
        return None, None

    def step(self) -> dict[str, float]:
        """Train on one batch -> figures: loss and its terms, lr, grad_norm, samples_per_s,
        data_wait_s, step_s, skipped (total non-finite steps skipped so far)."""
        cfg = self.config
        start = time.perf_counter()
        batch = self.source.next_batch(timeout=cfg.batch_timeout)
        data_wait = time.perf_counter() - start
        views = self.augmenter(batch, self.device)
        labels, confidence = self._labels(views)
        predictions = self.model(views.net_left, views.net_right, iters=cfg.iters)
        loss, figures = ns_loss(predictions, views.left, views.center, views.right, labels, confidence, cfg.loss)
        if self.scheduler is None:
            budget_lr = self.budget_lr()
            for group in self.optimizer.param_groups:
                group["lr"] = budget_lr
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.zero_grad(set_to_none=True)
        grad_norm = float("nan")
        if math.isfinite(figures["loss"]):
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip))
        if math.isfinite(grad_norm):
            self.optimizer.step()
            self._consecutive_skips = 0
        else:
            self.optimizer.zero_grad(set_to_none=True)
            self.skipped += 1
            self._consecutive_skips += 1
        if self.scheduler is not None:
            self.scheduler.step()
        self.steps_done += 1
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        elapsed = time.perf_counter() - start
        self.trained_seconds += elapsed
        final = predictions[-1].detach()
        if labels is not None:
            usable = torch.isfinite(labels) & (labels > 0)
            figures["epe_label"] = float(((final - labels).abs() * usable).sum() / usable.sum().clamp(min=1))
        figures.update(lr=lr, grad_norm=grad_norm, samples_per_s=len(final) / elapsed,
                       data_wait_s=data_wait, step_s=elapsed, skipped=float(self.skipped))
        self._after_step(figures, views, labels, final)
        if self._consecutive_skips >= cfg.max_consecutive_skips:
            raise LearnerError(f"{self._consecutive_skips} training steps in a row had a non-finite loss or "
                               "gradient: lower the lr or check the buffer's samples")
        return figures

    def _after_step(self, figures: dict, views: Views, labels, final: torch.Tensor) -> None:
        cfg, step = self.config, self.steps_done
        if step % cfg.log_every == 0 or step == cfg.steps:
            logged = dict(figures)
            if hasattr(self.source, "stats"):
                logged.update(_numeric(self.source.stats()))
            for key, value in logged.items():
                self.writer.add_scalar(key if "/" in key else f"train/{key}", value, step)
            self.metrics.append(step, logged)
        if cfg.image_every and step % cfg.image_every == 0:
            shown = labels if labels is not None else views.disparity
            self.writer.add_image("views", _picture(views, shown, final), step, dataformats="HWC")
        if self.validate is not None and cfg.validate_every and step % cfg.validate_every == 0:
            self.run_validation()
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            self.save_checkpoint()

    def run_validation(self) -> dict[str, float]:
        """Evaluate the current model with the validate hook; logs and returns its figures."""
        try:
            results = self.validate(self.model)
        finally:
            self.model.train()
        for key, value in results.items():
            self.writer.add_scalar(f"val/{key}", value, self.steps_done)
        self.validation_log.append(self.steps_done, results)
        return results

    def budget_spent(self) -> bool:
        """True once a time budget is set and trained_seconds has reached it."""
        return bool(self.budget_seconds) and self.trained_seconds >= self.budget_seconds

    def run(self, progress: bool = False) -> dict[str, float]:
        """Step until config.steps or the time budget is spent (then with a checkpoint of the
        last step); -> the last step's figures ({} when already done)."""
        from common.progress import Progress
        figures: dict[str, float] = {}
        # against the budget that decides: the steps, or the seconds of training (not wall time)
        with Progress("train", self.config.steps, "step", initial=self.steps_done, seconds=self.budget_seconds,
                      spent=self.trained_seconds, enabled=progress) as bar:
            while self.steps_done < self.config.steps and not self.budget_spent():
                figures = self.step()
                bar.update(spent=self.trained_seconds, loss=f"{figures['loss']:.3f}",
                           wait=f"{figures['data_wait_s']:.2f}s")
        if self.budget_spent():
            self.ensure_checkpoint()
        self.writer.flush()
        return figures

    def close(self) -> None:
        self.writer.close()


def _dataset_validator(spec: str, iters: int, device: torch.device) -> Callable[[torch.nn.Module], dict]:
    """fn(model) -> {"epe", "bad_tau", ...} on the stereo set ``spec`` ("KIND:PATH")."""
    from learner.datasets import open_dataset
    from learner.evaluate import evaluate, model_predictor
    samples = open_dataset(spec)

    def validate(model: torch.nn.Module) -> dict:
        result = evaluate(model_predictor(model, iters=iters, device=device), samples, name=spec)
        return {key: float(value) for key, value in (result["all"] or {}).items()}
    return validate
