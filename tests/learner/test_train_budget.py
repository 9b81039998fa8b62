"""The Learner's time-budget schedule: the one-cycle spans budget_seconds of training (summed
step times) or config.steps, whichever comes first, and a resume continues its lr sequence."""
from __future__ import annotations

import pytest
import torch

from learner.config import TrainConfig
from learner.models import save_checkpoint
from learner.schedule import ONE_CYCLE_DIV, ONE_CYCLE_FINAL_DIV, one_cycle_lr
from learner.train import Learner
from test_train import FAST, CyclingSource, batches, records  # noqa: F401  (fixtures)

LR, PCT = 2e-4, 0.3
END = LR / ONE_CYCLE_DIV / ONE_CYCLE_FINAL_DIV


def test_one_cycle_lr_warms_up_then_anneals_linearly():
    assert one_cycle_lr(0.0, LR, PCT) == pytest.approx(LR / ONE_CYCLE_DIV)
    assert one_cycle_lr(PCT / 2, LR, PCT) == pytest.approx((LR / ONE_CYCLE_DIV + LR) / 2)
    assert one_cycle_lr(PCT, LR, PCT) == pytest.approx(LR)
    assert one_cycle_lr((PCT + 1) / 2, LR, PCT) == pytest.approx((LR + END) / 2)
    assert one_cycle_lr(1.0, LR, PCT) == one_cycle_lr(3.0, LR, PCT) == pytest.approx(END)


def test_a_short_budget_anneals_the_lr_by_its_end_whatever_the_step_count(batches, tmp_path):  # noqa: F811
    config = TrainConfig(**dict(FAST, steps=10 ** 6, checkpoint_every=10 ** 6, lr=LR, pct_start=PCT))
    probe = Learner(config, CyclingSource(batches), tmp_path / "probe")
    budget = 6 * max(probe.step()["step_s"] for _ in range(2))   # a few steps' worth at this machine's load
    probe.close()
    learner = Learner(config, CyclingSource(batches), tmp_path / "run", budget_seconds=budget)
    lrs, trained = [], [0.0]                   # trained[i]: summed step_s before step i
    while trained[-1] < budget and len(lrs) < 500:
        figures = learner.step()
        lrs.append(figures["lr"])
        trained.append(trained[-1] + figures["step_s"])
    assert learner.trained_seconds == pytest.approx(trained[-1])
    assert 2 <= len(lrs) < 500
    for i, lr in enumerate(lrs):               # the curve at the larger of the two progresses
        assert lr == pytest.approx(one_cycle_lr(max(i / config.steps, trained[i] / budget), LR, PCT))
    assert lrs[0] == pytest.approx(LR / ONE_CYCLE_DIV)
    assert learner.step()["lr"] == pytest.approx(END)          # the budget is spent: the annealed end
    assert learner.step()["lr"] == pytest.approx(END)
    learner.close()


def test_with_a_long_budget_the_steps_set_the_progress(batches, tmp_path):  # noqa: F811
    config = TrainConfig(**dict(FAST, steps=8, checkpoint_every=100, lr=LR, pct_start=PCT))
    learner = Learner(config, CyclingSource(batches), tmp_path / "run", budget_seconds=1e9)
    lrs = [learner.step()["lr"] for _ in range(8)]
    assert lrs == pytest.approx([one_cycle_lr(i / 8, LR, PCT) for i in range(8)], rel=1e-6)
    learner.close()


def test_resume_continues_the_budget_lr_sequence(batches, tmp_path):  # noqa: F811
    # A budget much longer than the run: every lr is in the warm-up, set by the training seconds.
    config = TrainConfig(**dict(FAST, steps=10 ** 6, checkpoint_every=5, lr=LR, pct_start=PCT))
    budget = 100.0
    first = Learner(config, CyclingSource(batches), tmp_path / "run", budget_seconds=budget)
    for _ in range(5):
        first.step()
    trained, expected = first.trained_seconds, first.next_lr()
    assert expected == pytest.approx(one_cycle_lr(trained / budget, LR, PCT)) and trained > 0
    first.close()
    resumed = Learner(config, CyclingSource(batches, start=5), tmp_path / "run", resume=True, budget_seconds=budget)
    assert resumed.steps_done == 5 and resumed.trained_seconds == trained
    figures = resumed.step()
    assert figures["lr"] == expected
    assert resumed.trained_seconds == trained + figures["step_s"]
    assert resumed.step()["lr"] == pytest.approx(one_cycle_lr((trained + figures["step_s"]) / budget, LR, PCT))
    resumed.close()


def test_a_checkpoint_without_training_seconds_resumes_from_zero(batches, tmp_path):  # noqa: F811
    config = TrainConfig(**dict(FAST, steps=10 ** 6, checkpoint_every=3, lr=LR, pct_start=PCT))
    first = Learner(config, CyclingSource(batches), tmp_path / "run", budget_seconds=100.0)
    for _ in range(3):
        first.step()
    first.close()
    path = first.latest_checkpoint()
    payload = torch.load(path, weights_only=True)
    del payload["info"]["trained_seconds"]             # as written before the budget existed
    save_checkpoint(path, first.model, payload["info"])
    resumed = Learner(config, CyclingSource(batches, start=3), tmp_path / "run", resume=True, budget_seconds=100.0)
    assert resumed.steps_done == 3 and resumed.trained_seconds == 0.0
    assert resumed.step()["lr"] == pytest.approx(one_cycle_lr(3 / config.steps, LR, PCT))
    resumed.close()
