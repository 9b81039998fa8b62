"""configs/job-real.yaml and configs/job-release.yaml: the streaming job and the release recipe
on the ten real captures of ../shared/data/scenes. The slow tests run them small (one or two
captures, tiny NeRFs) in local mode; test_job_ray.py runs the first on Ray."""
from __future__ import annotations

import json

import pytest

from conftest import REAL, REAL_SMALL, ROOT, require_data, sets
from nsf.cli import main
from nsf.job.scenes import check_scene, parse_entry
from nsf.jobconfig import load_job

RELEASE = ROOT / "configs" / "job-release.yaml"

CAPTURES = ["fern", "fox", "fountain-P11", "entry-P10", "castle-P19", "castle-P30", "gold-cape", "ultraman",
            "stitch", "snow-miku"]


@pytest.mark.parametrize("config", [REAL, RELEASE], ids=["real", "release"])
def test_the_real_jobs_list_every_real_capture_and_each_is_there(config, tmp_path, monkeypatch):
    require_data("scenes")
    monkeypatch.chdir(tmp_path)                  # its capture paths are read against configs/, from anywhere
    job = load_job(config, tmp_path)
    entries = [parse_entry(text) for text in job.scenes]
    captures = [e for e in entries if e.kind == "capture"]
    assert [e.name for e in captures] == CAPTURES
    # the release adds the six procedural scenes of the recipe table's mix
    procedural = [e.name for e in entries if e.kind != "capture"]
    assert procedural == ([] if config == REAL else ["demo-room", "demo-objects", "demo-forward", "room-1",
                                                    "objects-1", "forward-1"])
    for entry in entries:
        check_scene(entry, tmp_path, job)        # JobError when a capture is missing


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_real_job_trains_on_real_captures_in_local_mode(tmp_path, monkeypatch, capsys):
    for name in ("fern", "fountain-P11"):
        require_data("scenes", name)
    monkeypatch.chdir(ROOT)
    ws = tmp_path / "ws"
    assert main(["run", str(REAL), "--local", "--workspace", str(ws), *sets(REAL_SMALL)]) == 0
    out = capsys.readouterr().out
    assert "nsf run: finished at step 3/3" in out
    for name, kind in (("fern", "forward"), ("fountain-P11", "inward")):
        assert json.loads((ws / "scenes" / name / "fit.json").read_text())["space"]["kind"] == kind
    assert main(["stats", str(ws / "buffers" / "real"), "--json"]) == 0
    scenes = json.loads(capsys.readouterr().out)["scenes"]
    assert set(scenes) == {"fern", "fountain-P11"} and all(s["count"] >= 1 for s in scenes.values()), scenes


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_release_recipe_trains_a_few_steps_on_a_real_capture(tmp_path, monkeypatch, capsys):
    require_data("scenes", "fern")
    monkeypatch.chdir(ROOT)
    ws = tmp_path / "ws"
    small = [item for item in REAL_SMALL if not item.startswith("scenes=")]
    assert main(["run", str(RELEASE), "--local", "--workspace", str(ws), *sets(small),
                 "--set", 'scenes=["fern=../shared/data/scenes/fern"]']) == 0
    assert "nsf run: finished at step 3/3" in capsys.readouterr().out
    assert (ws / "runs" / "release" / "checkpoints" / "step_0000003.pt").is_file()
    assert json.loads((ws / "scenes" / "fern" / "fit.json").read_text())["status"] == "done"
