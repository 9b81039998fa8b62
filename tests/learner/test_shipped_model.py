"""The shipped model (models/ns-tiny.pt, card models/README.md): weights only and small, named by
`--model ns-tiny` in nsf eval / predict / export, and better than the untrained network of its
preset on the real Motorcycle pair."""
from __future__ import annotations

import json

import torch

from learner.datasets import open_dataset
from learner.evaluate import evaluate, make_predictor
from learner.models import load_checkpoint, save_untrained
from nsf.cli import main
from nsf.modelref import SHIPPED, resolve_model

SCALE = 0.25      # Motorcycle at 185x125: a fast test


def test_the_shipped_model_is_weights_only_small_and_has_a_card(tmp_path):
    path = resolve_model("ns-tiny", tmp_path)
    assert path == SHIPPED / "ns-tiny.pt" and path.stat().st_size <= 5_000_000
    info = torch.load(path, weights_only=True)["info"]
    assert not {"optimizer", "scheduler", "rng"} & set(info), sorted(info)
    model, _ = load_checkpoint(path)
    assert model.config_name == "tiny-quarter"
    assert "ns-tiny" in (SHIPPED / "README.md").read_text()


def test_nsf_eval_by_name_beats_the_untrained_network_on_motorcycle(tmp_path, capsys):
    out = tmp_path / "shipped.json"
    assert main(["eval", "--model", "ns-tiny", "--dataset", "motorcycle", "--scale", str(SCALE),
                 "--json", str(out)]) == 0
    shipped = json.loads(out.read_text())["all"]
    preset = load_checkpoint(SHIPPED / "ns-tiny.pt")[0].config_name
    untrained_path = save_untrained(tmp_path / "untrained.pt", preset, seed=0)  # as the Learner starts it
    untrained = evaluate(make_predictor(model_path=untrained_path)[0], open_dataset("motorcycle"),
                         scale=SCALE)["all"]
    assert shipped["bad2"] < untrained["bad2"] - 20 and shipped["epe"] < untrained["epe"] / 2, (shipped, untrained)
