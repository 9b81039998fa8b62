"""The learner: draws triplet batches, augments them, trains a stereo network with the NS loss.

``Learner(config, source, run_dir)`` is a plain object (``nsf`` wraps it as a Ray actor). The
source is anything with ``next_batch(timeout) -> dict`` (the buffer's Reader, which prefetches
on a background thread so a step does not wait on storage) and optionally ``stats() -> dict``.

Run folder: ``checkpoints/step_NNNNNNN.pt`` (model + optimizer + step + training seconds + every
RNG state + a histogram of the labels trained on, which sets the model's ``--scale auto``; all
``torch.load(weights_only=True)``-loadable; the lr is a function of the step and the training seconds, learner.schedule, so a resume continues it), ``metrics.csv`` (one row per
logged step), ``validation.csv`` (one row per evaluation on the validation set), ``tb/``
(TensorBoard: every figure, buffer stats and a picture of input / label disparity / prediction).
"""
from __future__ import annotations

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
from common.record import AO, DISPARITY
from learner.augment import TripletAugmenter, Views
from learner.autoscale import LABEL_BINS, label_histogram
from learner.checkpoint_folder import checkpoint_files, checkpoint_name, newest_intact_checkpoint
from learner.config import TrainConfig
from learner.errors import LearnerError
from learner.losses import ns_loss
from learner.models import MODEL_CONFIGS, build_model, save_checkpoint
from learner.rng_state import rng_state, set_rng_state
from learner.run_log import CsvLog, numeric_figures
from learner.schedule import one_cycle_lr, run_progress


def _build(name: str, amp: bool, channels_last: bool) -> torch.nn.Module:
    """build_model(name) with the run-time options its config has (RAFT-Stereo: AMP, channels-last)."""
    fields = to_dict(MODEL_CONFIGS[name]) if name in MODEL_CONFIGS else {}
    options = {"mixed_precision": amp, "channels_last": channels_last}
    return build_model(name, **{k: v for k, v in options.items() if k in fields})


def check_run_folder(run_dir: str | Path, resume: bool) -> None:
    """LearnerError when `run_dir` already holds checkpoints and this is not a resume."""
    if not resume and checkpoint_files(Path(run_dir) / "checkpoints"):
        raise LearnerError(f"{run_dir} already holds checkpoints: resume it (--resume) or choose another run name")


def check_model(config: TrainConfig) -> None:
    """LearnerError unless config.model is a known model config whose stride divides config.crop.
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
    step, training seconds, RNG states); newer ones that do not load are renamed to
    ``*.pt.damaged`` with a warning on stderr. resume=False refuses a run_dir that already has
    checkpoints.
    evaluator: optional ``fn(model) -> dict of figures`` called every config.validate_every steps;
    by default the evaluation on the stereo set config.validation (learner.datasets, learner.evaluate).
    budget_seconds: the run's training time budget (seconds of steps, from the first); the
    one-cycle then spans whichever of config.steps and the budget comes first. None or 0: it spans
    config.steps (``next_lr``, learner.schedule).
    """

    def __init__(self, config: TrainConfig, source, run_dir: str | Path, resume: bool = False,
                 evaluator: Callable[[torch.nn.Module], dict] | None = None, budget_seconds: float | None = None):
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
        self.label_counts = torch.zeros(LABEL_BINS, dtype=torch.float64)   # the labels trained on (learner.autoscale)
        self.budget_seconds = budget_seconds or None
        self.augmenter = TripletAugmenter(config.augment, config.crop, seed=config.seed)
        self._consecutive_skips = 0
        self.checkpoint_dir = self.run_dir / "checkpoints"
        check_run_folder(self.run_dir, resume)
        latest = self._restore_newest_intact() if self.latest_checkpoint() is not None else None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        resumed = self.steps_done if latest is not None else None
        self.metrics = CsvLog(self.run_dir / "metrics.csv", resumed)
        self.evaluation_log = CsvLog(self.run_dir / "validation.csv", resumed)
        from torch.utils.tensorboard import SummaryWriter
        self.writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.steps_done + 1)
        self.evaluator = evaluator
        if self.evaluator is None and config.validate_every and config.validation:
            self.evaluator = _dataset_evaluator(config.validation, config.validation_iters, self.device)

    # -- checkpoints -----------------------------------------------------------------------
    def latest_checkpoint(self) -> Path | None:
        found = checkpoint_files(self.checkpoint_dir)
        return found[-1] if found else None

    def save_checkpoint(self) -> Path:
        """Write checkpoints/step_NNNNNNN.pt and drop all but the newest keep_checkpoints."""
        info = {"step": self.steps_done, "skipped": self.skipped,
                "optimizer": self.optimizer.state_dict(), "trained_seconds": self.trained_seconds,
                "rng": rng_state(self.augmenter), "train_config": to_dict(self.config),
                "label_histogram": self.label_counts.tolist()}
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
            if "label_histogram" in info:                                     # older checkpoints: none, counted from here
                self.label_counts = torch.tensor(info["label_histogram"], dtype=torch.float64)
        except (KeyError, RuntimeError, ValueError) as e:
            reason = f"no {e} entry" if isinstance(e, KeyError) else str(e).splitlines()[0]
            raise LearnerError(f"cannot resume from {path} ({reason}): "
                               "the checkpoint is damaged or from another model/config") from None

    def next_lr(self) -> float:
        """The next step's lr: the one-cycle at the run's progress, the larger of
        steps_done / config.steps and (under a budget) trained_seconds / budget_seconds."""
        progress = run_progress(self.steps_done, self.config.steps, self.trained_seconds, self.budget_seconds)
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
        self.label_counts += label_histogram(batch[DISPARITY.name], batch[AO.name], cfg.loss.confidence_threshold).cpu()
        views = self.augmenter(batch, self.device)
        labels, confidence = self._labels(views)
        predictions = self.model(views.net_left, views.net_right, iters=cfg.iters)
        loss, figures = ns_loss(predictions, views.left, views.center, views.right, labels, confidence, cfg.loss)
        lr = self.next_lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr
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
                logged.update(numeric_figures(self.source.stats()))
            for key, value in logged.items():
                self.writer.add_scalar(key if "/" in key else f"train/{key}", value, step)
            self.metrics.append(step, logged)
        if cfg.image_every and step % cfg.image_every == 0:
            from learner.step_picture import step_picture
            shown = labels if labels is not None else views.disparity
            self.writer.add_image("views", step_picture(views, shown, final), step, dataformats="HWC")
        if self.evaluator is not None and cfg.validate_every and step % cfg.validate_every == 0:
            self.run_evaluation()
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            self.save_checkpoint()

    def run_evaluation(self) -> dict[str, float]:
        """Evaluate the current model with the evaluator; logs (``val/`` in TensorBoard,
        validation.csv) and returns its figures."""
        try:
            results = self.evaluator(self.model)
        finally:
            self.model.train()
        for key, value in results.items():
            self.writer.add_scalar(f"val/{key}", value, self.steps_done)
        self.evaluation_log.append(self.steps_done, results)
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


def _dataset_evaluator(spec: str, iters: int, device: torch.device) -> Callable[[torch.nn.Module], dict]:
    """fn(model) -> {"epe", "bad_tau", ...} on the stereo set ``spec`` ("KIND:PATH")."""
    from learner.datasets import open_dataset
    from learner.evaluate import evaluate, model_predictor
    samples = open_dataset(spec)

    def evaluate_model(model: torch.nn.Module) -> dict:
        result = evaluate(model_predictor(model, iters=iters, device=device), samples, name=spec)
        return {key: float(value) for key, value in (result["all"] or {}).items()}
    return evaluate_model
