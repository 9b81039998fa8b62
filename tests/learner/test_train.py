"""The Learner: overfitting exact triplets with L_NS, exact resume, the non-finite guard,
checkpoints and logs, validation, ablation rows, and `nsf train` on a real Zarr buffer."""
from __future__ import annotations

import csv
import shutil

import cv2
import numpy as np
import pytest
import torch

from learner.config import AugmentConfig, TrainConfig
from learner.errors import LearnerError
from learner.train import Learner
from test_losses import render_triplets, stack

FAST = dict(model="tiny", iters=2, batch_size=2, crop=(32, 64), steps=20, checkpoint_every=10,
            log_every=5, image_every=10, device="cpu", augment=AugmentConfig(eraser_size=(4, 12)))


class CyclingSource:
    """Deterministic batches: the i-th call returns batches[(start + i) % len(batches)]."""

    def __init__(self, batches: list[dict], start: int = 0):
        self.batches, self.i = batches, start

    def next_batch(self, timeout=None) -> dict:
        batch = self.batches[self.i % len(self.batches)]
        self.i += 1
        return batch


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    return render_triplets(tmp_path_factory.mktemp("scene") / "room", n=3)


@pytest.fixture(scope="module")
def batches(records):
    return [stack([records[i], records[(i + 1) % 3]]) for i in range(3)]


def weights(learner: Learner) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in learner.model.state_dict().items()}


@pytest.mark.slow
def test_tiny_model_overfits_exact_triplets_with_the_ns_loss(records, tmp_path):
    batch = stack(records[:2])
    config = TrainConfig(model="tiny", iters=4, batch_size=2, crop=(64, 128), steps=120, lr=1.5e-3,
                         checkpoint_every=1000, log_every=1000, image_every=0, device="cpu",
                         augment=AugmentConfig(enabled=False))
    learner = Learner(config, CyclingSource([batch]), tmp_path / "run")
    first = learner.step()["epe_label"]
    learner.run()
    learner.model.eval()
    with torch.no_grad():
        left, right = (batch[k].permute(0, 3, 1, 2).float() for k in ("center", "right"))
        prediction = learner.model(left, right, iters=4)[-1][:, 0]
    truth = batch["disparity"]
    epe = float((prediction - truth).abs().mean())
    best_constant = float((truth - truth.median()).abs().mean())
    assert first > 5.0
    assert epe < 1.5 and epe < 0.5 * best_constant


def test_resume_equals_a_straight_run(batches, tmp_path):
    config = TrainConfig(**FAST, loss_row="H")
    straight = Learner(config, CyclingSource(batches), tmp_path / "straight")
    straight.run()
    first = Learner(config, CyclingSource(batches), tmp_path / "split")
    for _ in range(10):
        first.step()
    assert first.latest_checkpoint().name == "step_0000010.pt"
    first.close()
    resumed = Learner(config, CyclingSource(batches, start=10), tmp_path / "split", resume=True)
    assert resumed.steps_done == 10
    resumed.run()
    expected, got = weights(straight), weights(resumed)
    assert all(torch.allclose(expected[k], got[k], rtol=1e-5, atol=1e-6) for k in expected)
    assert resumed.optimizer.param_groups[0]["lr"] == pytest.approx(straight.optimizer.param_groups[0]["lr"])
    assert torch.equal(resumed.augmenter.get_state(), straight.augmenter.get_state())
    rows = lambda run: list(csv.DictReader((tmp_path / run / "metrics.csv").open()))  # noqa: E731
    assert [r["step"] for r in rows("split")] == [r["step"] for r in rows("straight")] == ["5", "10", "15", "20"]
    assert float(rows("split")[-1]["loss"]) == pytest.approx(float(rows("straight")[-1]["loss"]), rel=1e-4)


def test_checkpoints_count_the_labels_trained_on_across_a_resume_and_into_the_weights_file(batches, tmp_path):
    """The label histogram of each checkpoint (what `--scale auto` reads) counts every confident
    label of every batch drawn, goes on after a resume, and travels with weights_only."""
    from learner.autoscale import label_histogram, labels_quantile
    from learner.models import checkpoint_info, weights_only
    config = TrainConfig(**dict(FAST, steps=10, checkpoint_every=5))
    first = Learner(config, CyclingSource(batches), tmp_path / "run")
    for _ in range(5):
        first.step()
    first.close()
    resumed = Learner(config, CyclingSource(batches, start=5), tmp_path / "run", resume=True)
    resumed.run()
    resumed.close()
    expected = sum(label_histogram(torch.as_tensor(batches[i % 3]["disparity"]), torch.as_tensor(batches[i % 3]["ao"]), 0.5)
                   for i in range(10))
    info = checkpoint_info(resumed.latest_checkpoint())
    assert info["label_histogram"] == expected.tolist() and expected.sum() > 0
    slim = weights_only(resumed.latest_checkpoint(), tmp_path / "slim.pt")
    assert checkpoint_info(slim)["label_histogram"] == expected.tolist()
    assert 0 < labels_quantile(info["label_histogram"]) < 512


def test_checkpoints_load_weights_only_and_logs_are_written(batches, tmp_path):
    learner = Learner(TrainConfig(**dict(FAST, steps=10, keep_checkpoints=1, checkpoint_every=5)),
                      CyclingSource(batches), tmp_path / "run")
    learner.run()
    learner.close()
    found = sorted((tmp_path / "run" / "checkpoints").glob("*.pt"))
    assert [p.name for p in found] == ["step_0000010.pt"]
    payload = torch.load(found[0], weights_only=True)
    info = payload["info"]
    assert info["step"] == 10 and info["train_config"]["model"] == "tiny"
    assert set(info["rng"]) >= {"torch", "numpy", "python", "augment"}
    from learner.models import load_checkpoint
    model, _ = load_checkpoint(found[0])
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), learner.model.state_dict().values()))
    header = (tmp_path / "run" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"loss", "photometric", "disparity", "lr", "samples_per_s", "data_wait_s", "skipped"} <= set(header)
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))
    with pytest.raises(LearnerError, match="resume"):
        Learner(TrainConfig(**FAST), CyclingSource(batches), tmp_path / "run")


def test_ensure_checkpoint_writes_the_current_step_once(batches, tmp_path):
    learner = Learner(TrainConfig(**dict(FAST, checkpoint_every=2)), CyclingSource(batches), tmp_path / "run")
    for _ in range(3):
        learner.step()
    folder = tmp_path / "run" / "checkpoints"
    assert [p.name for p in sorted(folder.glob("*.pt"))] == ["step_0000002.pt"]
    written = learner.ensure_checkpoint()
    assert written == folder / "step_0000003.pt" and written.is_file()
    stamp = (written.stat().st_ino, written.stat().st_mtime_ns)     # a save renames a new file into place
    assert learner.ensure_checkpoint() == written
    assert (written.stat().st_ino, written.stat().st_mtime_ns) == stamp          # not written again
    learner.step()
    assert learner.ensure_checkpoint() == folder / "step_0000004.pt"           # written by the step itself
    assert [p.name for p in sorted(folder.glob("*.pt"))] == ["step_0000002.pt", "step_0000003.pt", "step_0000004.pt"]
    learner.close()


def test_non_finite_steps_are_skipped_and_counted(batches, tmp_path):
    learner = Learner(TrainConfig(**dict(FAST, max_consecutive_skips=3)), CyclingSource(batches), tmp_path / "run")
    learner.step()
    poisoned = next(iter(learner.model.parameters()))
    with torch.no_grad():
        poisoned.fill_(float("nan"))
    before = weights(learner)
    for expected in (1, 2):
        assert learner.step()["skipped"] == expected
    after = weights(learner)
    assert all(torch.equal(before[k], after[k]) or torch.isnan(before[k]).all() for k in before)
    assert learner.steps_done == 3
    with pytest.raises(LearnerError, match="non-finite"):
        learner.step()


@pytest.mark.parametrize("row", ["A", "B", "D", "I"])
def test_every_kind_of_loss_row_trains(batches, tmp_path, row):
    learner = Learner(TrainConfig(**dict(FAST, crop=(64, 128)), loss_row=row), CyclingSource(batches),
                      tmp_path / row)
    before = weights(learner)
    figures = learner.step()
    assert np.isfinite(figures["loss"]) and figures["loss"] > 0 and figures["skipped"] == 0
    assert any(not torch.equal(before[k], v) for k, v in weights(learner).items())


def test_validation_on_a_stereo_folder(records, batches, tmp_path):
    root = tmp_path / "set"
    for sub in ("left", "right", "gt"):
        (root / sub).mkdir(parents=True)
    for i, rec in enumerate(records[:2]):
        cv2.imwrite(str(root / "left" / f"{i}.png"), rec["center"][:, :, ::-1])
        cv2.imwrite(str(root / "right" / f"{i}.png"), rec["right"][:, :, ::-1])
        np.save(root / "gt" / f"{i}.npy", rec["disparity"])
    config = TrainConfig(**dict(FAST, steps=4, validate_every=2, validation=f"folder:{root}", validation_iters=2))
    learner = Learner(config, CyclingSource(batches), tmp_path / "run")
    learner.run()
    rows = list(csv.DictReader((tmp_path / "run" / "validation.csv").open()))
    assert [r["step"] for r in rows] == ["2", "4"]
    assert 0 < float(rows[-1]["epe"]) < 100 and "bad_tau" in rows[-1]
    assert learner.model.training                                  # back to training mode


def test_an_evaluator_given_replaces_the_dataset_evaluation_and_is_logged(batches, tmp_path):
    seen = []

    def evaluator(model):                       # the mean final disparity on one pair, in eval mode
        seen.append(model.training)
        model.eval()                            # the Learner puts it back in training mode
        left, right = (batches[0][k][:1].permute(0, 3, 1, 2).float() for k in ("center", "right"))
        with torch.no_grad():
            return {"mean_disparity": float(model(left[..., :32, :64], right[..., :32, :64], iters=2)[-1].mean())}
    config = TrainConfig(**dict(FAST, steps=4, validate_every=2, validation="folder:/never/opened"))
    learner = Learner(config, CyclingSource(batches), tmp_path / "run", evaluator=evaluator)
    learner.run()
    rows = list(csv.DictReader((tmp_path / "run" / "validation.csv").open()))
    assert [r["step"] for r in rows] == ["2", "4"] and seen == [True, True]
    again = learner.run_evaluation()
    assert again["mean_disparity"] == pytest.approx(float(rows[-1]["mean_disparity"]), rel=1e-5)
    assert learner.model.training
    learner.close()


def test_describe_lists_the_paper_model_size(capsys):
    from nsf.cli import main
    from nsf.commands.train import describe_presets
    sizes = {row["model"]: row["params"] for row in describe_presets()}
    assert abs(sizes["raft-stereo"] - 11.1e6) / 11.1e6 < 0.05
    assert sizes["tiny"] < sizes["raft-stereo-realtime"] < sizes["raft-stereo"]
    assert abs(sizes["cfnet"] - 22.24e6) / 22.24e6 < 0.01
    assert main(["train", "--describe"]) == 0
    out = capsys.readouterr().out
    assert "raft-stereo" in out and f"{sizes['raft-stereo']:,}" in out
    assert "cfnet" in out and f"{sizes['cfnet']:,}" in out


def test_nsf_train_on_a_zarr_buffer(records, tmp_path, capsys):
    from buffer import BufferConfig, Coordinator, Store, Writer
    from nsf.cli import main
    url = str(tmp_path / "buffers" / "b")
    store = Store.create(url, capacity=8, height=64, width=128)
    coordinator = Coordinator(BufferConfig(url=url, capacity=8, height=64, width=128, min_fill=0), store=store)
    writer = Writer(store, coordinator)
    for rec in records:
        writer.write(dict(rec, meta=dict(rec["meta"], scene="room")))
    coordinator.close()
    def args(steps: int, *extra: str) -> list[str]:
        return ["--workspace", str(tmp_path), "train", "tiny", "--buffer", "b", "--run", "r", "--steps", str(steps),
                "--set", "crop=[64,128]", "--set", "iters=2", "--set", "log_every=1", "--set", "device=cpu", *extra]
    assert main(args(3)) == 0
    run = tmp_path / "runs" / "r"
    assert (run / "checkpoints" / "step_0000003.pt").is_file()
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "buffer/ready" in header and "buffer/reader/batches" in header
    capsys.readouterr()
    assert main(args(3)) == 2                                       # exists: needs --resume
    assert "resume" in capsys.readouterr().err
    assert main(args(5, "--resume")) == 0
    assert (run / "checkpoints" / "step_0000005.pt").is_file()
    assert main(["--workspace", str(tmp_path), "train", "tiny", "--buffer", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
    # a time budget ends the run (with a checkpoint of its last step) long before its steps
    shutil.rmtree(run)
    assert main(args(10 ** 6, "--seconds", "1e-6")) == 0               # spent after its first step
    assert sorted(p.name for p in (run / "checkpoints").glob("step_*.pt")) == ["step_0000001.pt"]
    assert "at step 1/1000000" in capsys.readouterr().out
    assert main(args(3, "--seconds", "0")) == 2 and "--seconds 0" in capsys.readouterr().err
