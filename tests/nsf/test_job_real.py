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
    entries = [parse_entry(text) for text in job.scene_entries()]
    assert [e.name for e in entries if e.kind == "capture"] == CAPTURES == [parse_entry(t).name for t in job.scenes]
    # the release adds ten procedural scenes, a group with ns-tiny's NeRF and triplet settings: the recipe table's mix
    procedural = [e.name for e in entries if e.kind != "capture"]
    assert procedural == ([] if config == REAL else [
        "demo-room", "demo-objects", "demo-forward", "room-1", "objects-1", "forward-1", "room-2", "objects-2",
        "forward-2", "objects-3"])
    if config == RELEASE:
        group = job.groups["procedural"]
        assert group.triplets.disparity_range == (3.0, 28.0) and job.workers.triplets.disparity_range == (3.0, 20.0)
        assert (group.triplets.max_warp_ratio, job.workers.triplets.max_warp_ratio) == (0.0, 0.3)
        assert (group.nerf.fit.steps, job.nerf.fit.steps) == (1200, 1500) and job.runtime.max_seconds is None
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
    """The release run small: one capture, and one procedural scene in its group (tiny NeRFs)."""
    require_data("scenes", "fern")
    monkeypatch.chdir(ROOT)
    ws = tmp_path / "ws"
    small = [item for item in REAL_SMALL if not item.startswith("scenes=")]
    group = ['groups.procedural.scenes=["synth:demo-room:room"]', "groups.procedural.nerf.preset=tiny",
             "groups.procedural.nerf.fit.steps=40", "groups.procedural.nerf.fit.max_seconds=0",
             "groups.procedural.triplets.disparity_range=[1,12]", "synth.width=96", "synth.height=64",
             "synth.views=6"]
    assert main(["run", str(RELEASE), "--local", "--workspace", str(ws), *sets([*small, *group]),
                 "--set", 'scenes=["fern=../shared/data/scenes/fern"]']) == 0
    assert "nsf run: finished at step 3/3" in capsys.readouterr().out
    assert (ws / "runs" / "release" / "checkpoints" / "step_0000003.pt").is_file()
    fits = {name: json.loads((ws / "scenes" / name / "fit.json").read_text()) for name in ("fern", "demo-room")}
    assert {name: (f["status"], f["steps"]) for name, f in fits.items()} == {"fern": ("done", 150), "demo-room": ("done", 40)}
