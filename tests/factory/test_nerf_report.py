"""The fit report: `FitReport`'s fields are exactly the keys of the fit.json a real fit writes, it
reads back what it writes, refuses another version's keys, and `NerfFitter` stepped by hand
fits the same model `fit_scene` does."""
from __future__ import annotations

import json
from dataclasses import fields

import pytest
import torch

from factory.errors import FactoryError
from factory.nerf import NerfConfig, fit_scene
from factory.nerf.fit import NerfFitter
from factory.nerf.lifecycle import finished, model_paths
from factory.nerf.report import FitReport, FitSummary
from factory.scenes.synth import make_scene
from nsf.config import load, resolve_preset

SMALL = ["fit.batch_rays=64", "fit.samples_per_batch=4096", "occupancy.warmup_steps=4", "occupancy.update_every=4",
         "fit.eval_every=0", "fit.log_every=2"]


def tiny(steps: int) -> NerfConfig:
    return load(NerfConfig, resolve_preset("tiny", "nerf"), [("test", o) for o in [*SMALL, f"fit.steps={steps}"]])


def scene(root):
    make_scene(root, root.name, layout="room", n_views=6, width=48, height=32, seed=2, texture_size=16)
    return root


def test_fit_json_keys_are_the_reports_fields_and_it_reads_back_what_it_writes(tmp_path):
    root = scene(tmp_path / "s")
    first = fit_scene(root, tiny(6), progress=False)
    second = fit_scene(root, tiny(4), progress=False, force=True)      # weighed against the first: compared_with
    written = json.loads(model_paths(root, "model")[1].read_text())
    assert list(written) == [f.name for f in fields(FitReport)]
    assert set(written["compared_with"]) == {f.name for f in fields(FitSummary)}
    assert second.compared_with == first.brief() and second.outcome == "forced"
    assert FitReport.from_json(written) == second == finished(root)
    for report in (first, second):
        assert FitReport.from_json(json.loads(json.dumps(report.to_json()))) == report
    assert second.summary() == f"preset tiny, 4 steps, held-out {second.heldout_psnr:.2f} dB"
    with pytest.raises(FactoryError, match=r"^fit report from another NS-Factory version \(missing \['budget'\], "
                                           r"unknown \['spent'\]\)$"):
        FitReport.from_json({**{k: v for k, v in written.items() if k != "budget"}, "spent": 1.0})


def test_a_fitter_stepped_by_hand_fits_what_fit_scene_fits(tmp_path):
    whole, by_hand = scene(tmp_path / "whole"), scene(tmp_path / "hand")
    straight = fit_scene(whole, tiny(8), progress=False)
    fitter = NerfFitter(by_hand, tiny(8))
    logs = [fitter.step() for _ in range(8)]
    assert [log.last for log in logs] == [False] * 7 + [True] and fitter.steps == 8
    report = fitter.finish(progress=False)
    assert [r["train_psnr"] for r in report.psnr_curve] == [r["train_psnr"] for r in straight.psnr_curve]
    assert report.heldout_psnr == straight.heldout_psnr
    a = torch.load(model_paths(whole, "model")[0], weights_only=True)["state"]
    b = torch.load(model_paths(by_hand, "model")[0], weights_only=True)["state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
