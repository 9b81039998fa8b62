"""configs/job-real.yaml: the streaming job on the ten real captures of ../shared/data/scenes.
The slow test runs it small (two captures, tiny NeRFs) in local mode; test_job_ray.py runs the
same on Ray."""
from __future__ import annotations

import json

import pytest

from conftest import REAL, REAL_SMALL, ROOT, require_data, sets
from nsf.cli import main
from nsf.job.scenes import check_scene, parse_entry
from nsf.jobconfig import load_job

CAPTURES = ["fern", "fox", "fountain-P11", "entry-P10", "castle-P19", "castle-P30", "gold-cape", "ultraman",
            "stitch", "snow-miku"]


def test_the_real_job_lists_every_real_capture_and_each_is_there(tmp_path, monkeypatch):
    require_data("scenes")
    monkeypatch.chdir(tmp_path)                  # its capture paths are read against configs/, from anywhere
    job = load_job(REAL, tmp_path)
    entries = [parse_entry(text) for text in job.scenes]
    assert [e.name for e in entries] == CAPTURES and {e.kind for e in entries} == {"capture"}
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
