"""The Learner's one lr schedule (learner.schedule): without a time budget too, every step's lr is
one_cycle_lr at steps_done / config.steps, and a resumed run's lr at a step is the uninterrupted
run's (the schedule is a function of what the checkpoint keeps, no scheduler state)."""
from __future__ import annotations

import pytest
import torch

from learner.config import TrainConfig
from learner.schedule import one_cycle_lr
from learner.train import Learner
from test_train import FAST, CyclingSource, batches, records  # noqa: F401  (fixtures)

LR, PCT, STEPS = 2e-4, 0.3, 8


def _lrs(learner: Learner, count: int) -> list[float]:
    return [learner.step()["lr"] for _ in range(count)]


def test_the_lr_is_the_one_cycle_of_the_steps_and_a_resume_continues_it(batches, tmp_path):  # noqa: F811
    config = TrainConfig(**dict(FAST, steps=STEPS, checkpoint_every=4, lr=LR, pct_start=PCT))
    straight = Learner(config, CyclingSource(batches), tmp_path / "straight")
    expected = _lrs(straight, STEPS)
    straight.close()
    assert expected == pytest.approx([one_cycle_lr(i / STEPS, LR, PCT) for i in range(STEPS)], rel=1e-9)

    first = Learner(config, CyclingSource(batches), tmp_path / "split")
    head = _lrs(first, 4)
    first.close()
    info = torch.load(first.latest_checkpoint(), weights_only=True)["info"]
    assert info["step"] == 4 and "scheduler" not in info            # nothing but the step to restore
    resumed = Learner(config, CyclingSource(batches, start=4), tmp_path / "split", resume=True)
    assert resumed.next_lr() == expected[4]
    tail = _lrs(resumed, 4)
    resumed.close()
    assert head + tail == expected                                   # the same lr at every step, exactly


def test_a_run_resumed_with_more_steps_stretches_its_cycle_from_where_it_is(batches, tmp_path):  # noqa: F811
    config = TrainConfig(**dict(FAST, steps=STEPS, checkpoint_every=4, lr=LR, pct_start=PCT))
    first = Learner(config, CyclingSource(batches), tmp_path / "run")
    _lrs(first, 4)
    first.close()
    longer = TrainConfig(**dict(FAST, steps=4 * STEPS, checkpoint_every=4, lr=LR, pct_start=PCT))
    resumed = Learner(longer, CyclingSource(batches, start=4), tmp_path / "run", resume=True)
    assert _lrs(resumed, 2) == pytest.approx([one_cycle_lr(s / (4 * STEPS), LR, PCT) for s in (4, 5)], rel=1e-9)
    resumed.close()
