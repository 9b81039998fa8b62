"""`--model` of nsf eval / predict / export takes a checkpoint file, a run folder (its newest
intact checkpoint) or a run name under WORKSPACE/runs/; anything else is a one-line error that
lists what was tried."""
from __future__ import annotations

import json

import pytest
import torch

from common.pfm import read_pfm
from conftest import shifted_pair
from learner.models import build_model, load_checkpoint, save_checkpoint
from nsf.cli import main
from nsf.modelref import resolve_model, shipped_models


@pytest.fixture
def run(tmp_path):
    """WORKSPACE/runs/t3 with two untrained tiny checkpoints (steps 2 and 4, different weights)."""
    folder = tmp_path / "ws" / "runs" / "t3"
    for step in (2, 4):
        torch.manual_seed(step)
        save_checkpoint(folder / "checkpoints" / f"step_{step:07d}.pt", build_model("tiny"), {"step": step})
    return folder


def _step(path) -> int:
    return load_checkpoint(path)[1]["step"]


def test_every_form_names_the_newest_checkpoint(run, tmp_path):
    ws = tmp_path / "ws"
    newest = run / "checkpoints" / "step_0000004.pt"
    older = run / "checkpoints" / "step_0000002.pt"
    assert resolve_model(older, ws) == older                              # a checkpoint file
    assert resolve_model(run, ws) == newest                               # a run folder
    assert resolve_model(run / "checkpoints", ws) == newest               # its checkpoints folder
    assert resolve_model("t3", ws) == newest                              # a run name
    assert _step(resolve_model("t3", ws)) == 4


def test_a_damaged_newest_checkpoint_is_skipped_with_a_warning(run, tmp_path, capsys):
    newest = run / "checkpoints" / "step_0000004.pt"
    newest.write_bytes(newest.read_bytes()[:2048])                         # cut short
    found = resolve_model(run, tmp_path / "ws")
    assert found == run / "checkpoints" / "step_0000002.pt" and _step(found) == 2
    assert capsys.readouterr().err.strip() == (f"warning: checkpoint {newest} is damaged (it does not load); "
                                               f"using step_0000002.pt")
    assert newest.stat().st_size == 2048                                   # left where it was


def test_nothing_matching_is_one_line_listing_what_was_tried(run, tmp_path, capsys):
    ws = tmp_path / "ws"
    code = main(["export", "--workspace", str(ws), "--model", "t4", "--format", "torchscript",
                 "--out", str(tmp_path / "m.pt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0] == (f"nsf: error: --model t4: no checkpoint found (tried t4 as a file, shipped models "
                      f"{shipped_models()}, t4/checkpoints/step_*.pt, t4/step_*.pt, {ws}/runs/t4/checkpoints/step_*.pt, "
                      f"{ws}/runs/t4/step_*.pt); pass a .pt file, a shipped model's name, a run folder or a run "
                      f"name under {ws}/runs")
    for stale in (run / "checkpoints" / "step_0000002.pt", run / "checkpoints" / "step_0000004.pt"):
        stale.write_bytes(b"PK")
    assert main(["export", "--workspace", str(ws), "--model", "t3", "--format", "torchscript",
                 "--out", str(tmp_path / "m.pt")]) == 2
    assert "no checkpoint in" in capsys.readouterr().err and not (tmp_path / "m.pt").exists()


def test_export_weights_keeps_the_network_and_drops_the_training_state(run, tmp_path, capsys):
    source = run / "checkpoints" / "step_0000004.pt"
    payload = torch.load(source, weights_only=True)
    payload["info"].update(optimizer={"state": {}, "blob": torch.zeros(1_000_000)}, trained_seconds=12.5)
    torch.save(payload, source)                                            # a training checkpoint's extras
    out = tmp_path / "small.pt"
    assert main(["export", "--workspace", str(tmp_path / "ws"), "--model", "t3", "--format", "weights",
                 "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"export: {source} -> {out} (weights only, ")
    model, info = load_checkpoint(out)
    original, _ = load_checkpoint(source)
    assert info == {"step": 4, "trained_seconds": 12.5, "source": str(source)}
    assert out.stat().st_size < source.stat().st_size / 2
    for key, value in original.state_dict().items():
        assert torch.equal(model.state_dict()[key], value), key


def test_eval_predict_and_export_take_a_run_folder_or_name(run, tmp_path, capsys, monkeypatch):
    ws = tmp_path / "ws"
    data = shifted_pair(tmp_path / "data")
    monkeypatch.chdir(tmp_path)                                  # "ws/runs/t3": a relative run folder
    assert main(["eval", "--workspace", str(ws), "--model", "ws/runs/t3", "--dataset", f"folder:{data}",
                 "--json", str(tmp_path / "r.json"), "--iters", "2", "--device", "cpu"]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["method"].startswith("t3 step 4 (tiny, 2 iters)") and result["n_images"] == 1

    out = tmp_path / "d.pfm"
    assert main(["predict", "--workspace", str(ws), "--model", "t3", str(data / "left" / "a.png"),
                 str(data / "right" / "a.png"), "--out", str(out), "--iters", "2", "--device", "cpu"]) == 0
    assert read_pfm(out).shape == (32, 64)

    capsys.readouterr()
    assert main(["export", "--workspace", str(ws), "--model", "t3", "--format", "torchscript",
                 "--out", str(tmp_path / "m.pt"), "--size", "64x32", "--iters", "2"]) == 0
    assert f"export: {run / 'checkpoints' / 'step_0000004.pt'} -> " in capsys.readouterr().out
