"""`--scale auto`: the coarse estimate of a pair's disparities and the scale the rule picks from it,
on textured pairs of known, constant disparity, through the library and through `nsf eval` /
`nsf predict` (the scale printed per pair and recorded in --json)."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from common.pfm import read_pfm, write_pfm
from learner.autoscale import NETWORK, REFERENCE_LABELS_PX, AutoScale, auto_scale_for, label_histogram, labels_quantile
from learner.datasets import StereoSample
from learner.evaluate import evaluate, zero_predictor
from learner.sgbm import coarse_top_disparity
from nsf.cli import main

HEIGHT, WIDTH = 240, 640


def _texture(width: int, seed: int = 0) -> np.ndarray:
    """Smooth random colour texture [HEIGHT, width, 3] uint8 (blurred noise: SGBM matches it)."""
    noise = np.random.default_rng(seed).integers(0, 255, (HEIGHT, width, 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 1.5)


def shifted(disparity: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) of WIDTH x HEIGHT whose disparity is ``disparity`` px everywhere: the left
    pixel at x is the right one at x - d (right = the texture shifted by d)."""
    big = _texture(WIDTH + disparity)
    return big[:, :WIDTH].copy(), big[:, disparity:disparity + WIDTH].copy()


def rule_scale(disparity: float, rule: AutoScale = NETWORK) -> float:
    """The scale the documented rule gives a pair whose largest disparity is ``disparity``."""
    if disparity <= rule.target_px:
        return 1.0
    return max(rule.min_scale, math.floor(rule.target_px / disparity / rule.step) * rule.step)


@pytest.mark.parametrize("disparity", [12, 40, 90, 130, 300])
def test_coarse_estimate_finds_the_known_disparity(disparity):
    left, right = shifted(disparity)
    top = coarse_top_disparity(left, right)
    assert top == pytest.approx(disparity, abs=3.0)  # coarse pass at 1/2: 2 px steps, 1/16 sub-pixel


@pytest.mark.parametrize("disparity, expected", [(12, 1.0), (60, 1.0), (90, 0.625), (130, 0.5), (300, 0.25)])
def test_auto_scale_picks_the_rules_scale(disparity, expected):
    assert NETWORK.target_px == 66.0 and NETWORK.step == 0.125 and NETWORK.min_scale == 0.25
    assert rule_scale(disparity) == expected  # the rule, worked by hand for the parameters
    left, right = shifted(disparity)
    assert NETWORK.choose(left, right) == expected


def test_a_model_trained_on_narrower_disparities_gets_a_proportionally_smaller_target():
    """auto_scale_for reads the label histogram a checkpoint keeps: its LABEL_QUANTILE quantile
    over REFERENCE_LABELS_PX scales the NETWORK target; no histogram (ns-tiny's) keeps it."""
    assert auto_scale_for(None, None) is NETWORK and auto_scale_for(None, {"step": 3}) is NETWORK
    assert auto_scale_for("sgbm", None).target_px is None
    ones = torch.ones(8, 100)                                             # confidence 1: every label counts
    labels = torch.arange(800, dtype=torch.float32).reshape(8, 100) % 40 / 2 + 0.25   # uniform over [0.25, 20)
    counts = label_histogram(labels, ones, 0.5)
    assert counts.sum() == 800 and counts[:20].sum() == 800
    assert labels_quantile(counts) == 17.5                               # 90 % lie below 18 px: the bin [17, 18)
    assert label_histogram(labels, torch.full_like(ones, 0.5), 0.5).sum() == 0   # at the threshold: dropped
    rule = auto_scale_for(None, {"label_histogram": counts.tolist()})
    assert rule.target_px == round(NETWORK.target_px * 17.5 / REFERENCE_LABELS_PX, 1)
    assert rule.target_px < NETWORK.target_px
    left, right = shifted(60)                                             # within NETWORK's target: full size
    assert NETWORK.choose(left, right) == 1.0
    assert rule.choose(left, right) == rule_scale(60, rule) < 1.0


def test_no_texture_and_classical_methods_stay_at_full_size():
    flat = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
    top = coarse_top_disparity(flat, flat)
    assert top is None or top < NETWORK.target_px
    assert NETWORK.choose(flat, flat) == 1.0
    left, right = shifted(200)
    assert AutoScale(target_px=None).choose(left, right) == 1.0


def test_evaluate_records_each_pairs_scale():
    samples = [StereoSample(f"d{d}", *shifted(d), np.full((HEIGHT, WIDTH), float(d), np.float32), None, None)
               for d in (20, 130)]
    result = evaluate(zero_predictor(), samples, scale=NETWORK)
    assert result["scale"] == "auto"
    assert [row["scale"] for row in result["per_image"]] == [1.0, 0.5]
    forced = evaluate(zero_predictor(), samples, scale=0.5)
    assert forced["scale"] == 0.5 and {row["scale"] for row in forced["per_image"]} == {0.5}


def test_eval_and_predict_choose_print_and_record_the_scale(tmp_path, capsys):
    from learner.models import build_model, save_checkpoint

    disparity = 130  # auto: 66 / 130 = 0.51 -> 0.5
    left, right = shifted(disparity)
    data = tmp_path / "data"
    for sub in ("left", "right", "gt"):
        (data / sub).mkdir(parents=True)
    cv2.imwrite(str(data / "left" / "a.png"), left[:, :, ::-1])
    cv2.imwrite(str(data / "right" / "a.png"), right[:, :, ::-1])
    write_pfm(data / "gt" / "a.pfm", np.full((HEIGHT, WIDTH), float(disparity), np.float32))
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build_model("tiny"), {"step": 0})
    model = ["--model", str(ckpt), "--iters", "1", "--device", "cpu"]

    assert main(["eval", *model, "--dataset", f"folder:{data}", "--json", str(tmp_path / "auto.json")]) == 0
    out = capsys.readouterr().out
    assert "auto scale (0.5x)" in out
    auto = json.loads((tmp_path / "auto.json").read_text())
    assert auto["scale"] == "auto" and auto["per_image"][0]["scale"] == 0.5
    assert main(["eval", *model, "--dataset", f"folder:{data}", "--scale", "0.75",
                 "--json", str(tmp_path / "forced.json")]) == 0
    forced = json.loads((tmp_path / "forced.json").read_text())
    assert forced["scale"] == 0.75 and forced["per_image"][0]["scale"] == 0.75
    assert main(["eval", "--method", "sgbm", "--dataset", f"folder:{data}", "--json", str(tmp_path / "sgbm.json")]) == 0
    assert json.loads((tmp_path / "sgbm.json").read_text())["per_image"][0]["scale"] == 1.0
    capsys.readouterr()

    pfm = tmp_path / "d.pfm"
    assert main(["predict", *model, str(data / "left" / "a.png"), str(data / "right" / "a.png"), "--out", str(pfm)]) == 0
    assert "a.png (640x240) at input scale 0.5 (auto)" in capsys.readouterr().out
    assert read_pfm(pfm).shape == (HEIGHT, WIDTH)  # written at the pair's size
