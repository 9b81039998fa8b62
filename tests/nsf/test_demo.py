"""`nsf demo --fast` end to end: scenes -> SfM -> NeRFs -> streaming job -> evaluation -> report."""
from __future__ import annotations

import json
import re

import cv2
import pytest
from conftest import require_data

from learner.models import load_checkpoint
from nsf.cli import main
from nsf.modelref import SHIPPED_LABEL


@pytest.mark.slow
@pytest.mark.timeout(1200)      # ~2 min on 2 idle cores; a shared, loaded machine needs far longer
def test_fast_demo_writes_a_complete_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--fast", "--out", str(out)]) == 0

    for name in ("report.md", "metrics.json", "model.pt", "demo.json", "job-demo.yaml"):
        assert (out / name).is_file(), name
    report = (out / "report.md").read_text()
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert {"pictures/triplets.png", "pictures/buffer-disparity.png", "pictures/loss.png",
            "pictures/predictions-motorcycle.png", "pictures/metrics.png"} <= set(pictures)
    for rel in pictures:
        assert (out / rel).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", rel
        image = cv2.imread(str(out / rel))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 100, rel

    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["motorcycle"]) == {"trained", "untrained", "sgbm", SHIPPED_LABEL}   # models/ns-tiny.pt's row
    for result in metrics["motorcycle"].values():
        assert result["n_images"] == 1 and 0.0 <= result["all"]["bad2"] <= 100.0
    # the trained and untrained networks are different weights, so their errors differ
    assert metrics["motorcycle"]["trained"]["all"]["epe"] != metrics["motorcycle"]["untrained"]["all"]["epe"]
    assert metrics["motorcycle"][SHIPPED_LABEL]["all"]["epe"] < metrics["motorcycle"]["untrained"]["all"]["epe"]
    assert f"{SHIPPED_LABEL} = the model shipped in models/" in report
    summary = json.loads((out / "demo.json").read_text())
    assert "nsf eval --model ns-tiny --dataset motorcycle" in summary["eval_commands"]["motorcycle"][SHIPPED_LABEL]

    model, info = load_checkpoint(out / "model.pt")
    assert model.config_name == summary["job"]["learner"]["model"] == "tiny-quarter" and info["step"] >= 1
    assert [s["registered"] for s in summary["scenes"]] == [s["total"] for s in summary["scenes"]]
    assert all(s["rotation_error_deg"] < 5.0 for s in summary["scenes"])
    assert set(summary["stage_seconds"]) == {"scenes", "nerf", "train", "eval", "report"}
    assert "stage 3/5" in capsys.readouterr().out


def test_the_demo_trains_its_job_file_changed_only_by_its_command_line(tmp_path):
    import yaml

    from nsf.config import resolve_preset, to_dict
    from nsf.demo import demo_job, write_job
    from nsf.jobconfig import load_job
    ws = tmp_path / "ws"
    shipped = to_dict(load_job(resolve_preset("demo", "job"), ws))
    assert to_dict(write_job(demo_job(), tmp_path, ws)[1]) == shipped          # nothing added in code

    # a value changed in the job file is the value the demo's job trains with
    raw = yaml.safe_load(resolve_preset("demo", "job").read_text())
    raw["buffer"]["capacity"], raw["learner"]["lr"] = 77, 1.5e-3
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(raw))
    _, job = write_job(demo_job(path=tmp_path / "mine.yaml"), tmp_path, ws)
    assert (job.buffer.capacity, job.learner.lr) == (77, 1.5e-3)

    # --minutes and --set change what they name and nothing else
    _, job = write_job(demo_job(minutes=3, overrides=["synth.views=10"]), tmp_path, ws)
    changed = to_dict(job)
    assert changed["runtime"]["max_seconds"] == 180.0 and changed["synth"]["views"] == 10
    changed["runtime"]["max_seconds"], changed["synth"]["views"] = shipped["runtime"]["max_seconds"], shipped["synth"]["views"]
    assert changed == shipped

    # --fast: the overlay's keys over the job file, the rest of it unchanged
    _, fast = write_job(demo_job(fast=True), tmp_path, ws)
    assert (fast.buffer.height, fast.buffer.width, fast.nerf.preset) == (64, 128, "tiny")
    assert fast.learner.loss_row == "I" and fast.buffer.sampler == "scene_balanced"
    # the written job file is the one `nsf run` reads
    assert to_dict(load_job(tmp_path / "job-demo.yaml", ws)) == to_dict(fast)


def test_demo_rejects_bad_minutes_and_foreign_out(tmp_path, capsys):
    assert main(["demo", "--minutes", "0", "--out", str(tmp_path / "a")]) == 2
    assert "--minutes" in capsys.readouterr().err
    foreign = tmp_path / "b" / "workspace"
    (foreign / "scenes").mkdir(parents=True)
    assert main(["demo", "--fast", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not made by nsf demo" in err[0]
    assert (foreign / "scenes").is_dir()          # nothing of the user's deleted


def test_demo_names_a_missing_capture(tmp_path, capsys):
    assert main(["demo", "--scenes", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0]


def test_demo_adds_captures_as_scene_add_does(tmp_path, capsys):
    from nsf.demo import capture_scenes
    fern = require_data("scenes", "fern").resolve()
    ws = tmp_path / "ws"
    (row,) = capture_scenes([fern], ws)
    assert f"scene add: 'fern' from llff {fern}: 20 images 504x378" in capsys.readouterr().out
    assert row["name"] == "fern" and row["kind"] == f"capture (llff) {fern}" and row["root"] == str(ws / "scenes" / "fern")
    assert row["images"] == row["registered"] == row["total"] == 20 and (ws / "scenes" / "fern" / "scene.json").is_file()


def test_report_commands_reproduce_its_metrics_table(tmp_path, monkeypatch, capsys):
    import shlex

    import torch

    from learner.models import build_model, save_checkpoint
    from nsf.demo import demo_config, evaluate_all, untrained_checkpoint
    from nsf.report import metric_rows, reproduce_block
    require_data("stereo", "middlebury-2001-2006")            # the table's Middlebury rows
    config = demo_config(fast=True)                           # inputs at 0.2x, 2 Middlebury pairs
    torch.manual_seed(1)
    model = save_checkpoint(tmp_path / "model.pt", build_model("tiny"), {"step": 1})
    checkpoints = {"trained": model, "untrained": untrained_checkpoint(0, model, tmp_path / "untrained.pt")}
    metrics, _, _, commands = evaluate_all(config, checkpoints)
    _, table = metric_rows(metrics)
    lines = reproduce_block(commands).split("```")[1].strip().splitlines()
    assert len(lines) == len(table) == 6
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)                               # the report says: run in its folder
    for n, (line, row) in enumerate(zip(lines, table)):
        argv = shlex.split(line)
        assert argv[:2] == ["nsf", "eval"] and "--scale" in argv
        assert main(argv[1:] + ["--json", f"row{n}.json"]) == 0
        result = json.loads((tmp_path / f"row{n}.json").read_text())
        _, (again,) = metric_rows({row[0]: {row[1]: result}})
        assert again == row, line
        assert result["all"] == pytest.approx(metrics[row[0]][row[1]]["all"], rel=1e-6)
        assert result["scale"] == config.eval_scale
    assert "inputs at 0.2x" in capsys.readouterr().out
