"""Scene groups of a job (nsf.jobconfig `groups`): scenes fitted and rendered with their own nerf
and triplet settings into the job's one buffer. The loader makes each group's sections whole
(the job's under the group's keys), and a real local run fits and renders each scene by its
group's settings."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from buffer import Store
from conftest import TINY_SMALL, sets
from nsf.cli import main
from nsf.config import ConfigError, from_dict, to_dict
from nsf.errors import JobError
from nsf.job.scenes import scene_group
from nsf.jobconfig import OWN_GROUP, JobConfig, load_job

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "job-tiny.yaml"
SMALL = [*TINY_SMALL, "learner.steps=4", "learner.checkpoint_every=4"]


def _job_with_groups(folder: Path, groups: dict, scenes: list[str] | None = None) -> Path:
    """configs/job-tiny.yaml with `groups` (and `scenes`) written to folder/job.yaml."""
    raw = yaml.safe_load(TINY.read_text())
    raw["groups"] = groups
    if scenes is not None:
        raw["scenes"] = scenes
    raw["workers"]["triplets"]["preset"] = str(ROOT / "configs" / "triplets-default.yaml")
    raw["nerf"]["preset"] = "tiny"
    path = folder / "job.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_groups_sections_are_the_jobs_under_its_own_keys(tmp_path):
    (tmp_path / "caps").mkdir()
    path = _job_with_groups(tmp_path, {"wide": {
        "scenes": ["synth:w1:objects", "desk=caps/desk.mp4"],
        "nerf": {"fit": {"steps": 7}},
        "triplets": {"disparity_range": [10.0, 14.0], "row_views": 5}}})
    config = load_job(path, tmp_path / "ws")
    own, wide = config.scene_groups()[OWN_GROUP], config.groups["wide"]
    assert own.scenes == ["synth:tiny-room:room", "synth:tiny-forward:forward"]
    assert config.scene_entries() == [*own.scenes, "synth:w1:objects", f"desk={tmp_path / 'caps' / 'desk.mp4'}"]
    assert wide.triplets.disparity_range == (10.0, 14.0) and wide.triplets.row_views == 5
    assert own.triplets.disparity_range == (2.0, 16.0)                  # the job's, untouched
    # everything the group does not give is the job's: its other triplet keys, its buffer size, its NeRF
    assert wide.triplets.min_ao_fraction == own.triplets.min_ao_fraction == 0.3
    assert (wide.triplets.height, wide.triplets.width) == (config.buffer.height, config.buffer.width)
    assert wide.nerf.fit.steps == 7 and config.nerf.fit.steps != 7
    assert wide.nerf.preset == "tiny" and wide.nerf.encoder == config.nerf.encoder
    assert scene_group(config, "w1") is wide and scene_group(config, "desk") is wide
    assert scene_group(config, "tiny-room") == own and scene_group(config, "attached-later") == own
    assert from_dict(JobConfig, to_dict(config)) == config               # what crosses Ray is plain values
    # --set reaches a group's keys; a group's own preset starts its section from that preset
    set_ = load_job(path, tmp_path / "ws", ["groups.wide.triplets.disparity_range=[5,6]",
                                            "groups.wide.nerf.preset=cpu"])
    assert set_.groups["wide"].triplets.disparity_range == (5.0, 6.0)
    wide_cpu = set_.groups["wide"].nerf
    assert wide_cpu.preset == "cpu" and wide_cpu.fit.steps == 7          # the group's key over the cpu preset
    assert wide_cpu.encoder.kind == "tensorf" and wide_cpu.encoder != config.nerf.encoder


@pytest.mark.parametrize("groups, message", [
    ({"bad name": {"scenes": ["synth:x"]}}, "groups: name 'bad name': use letters, digits, - and _"),
    ({"g": {"scenes": []}}, r"groups.g.scenes: list at least one scene, or remove the group"),
    ({"g": {"scenes": ["synth:x"], "triplets": {"height": 32}}}, r"groups.g.triplets height/width 32/96 differ"),
    ({"g": {"scenes": ["synth:x"], "triplets": {"disparty_range": [1, 2]}}}, r"groups.g.triplets.disparty_range: unknown key"),
    ({"g": ["synth:x"]}, r"groups.g: expected a mapping \(scenes, nerf, triplets\)"),
])
def test_a_bad_group_is_refused_naming_it(tmp_path, groups, message):
    with pytest.raises(ConfigError, match=message):
        load_job(_job_with_groups(tmp_path, groups), tmp_path / "ws")


def test_a_scene_in_the_job_and_in_a_group_is_refused_before_anything_is_made(tmp_path, capsys):
    path = _job_with_groups(tmp_path, {"g": {"scenes": ["synth:tiny-room:objects"]}})
    ws = tmp_path / "ws"
    assert main(["run", str(path), "--local", "--workspace", str(ws)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["nsf: error: scene 'tiny-room' is listed twice in the job"], err
    assert not (ws / "scenes").exists()
    with pytest.raises(JobError, match="listed twice"):
        from nsf.job.scenes import prepare_scenes
        prepare_scenes(load_job(path, ws), ws)


@pytest.mark.slow
def test_each_scene_is_fitted_and_rendered_with_its_groups_settings(tmp_path):
    """One local run, one scene in the job's own settings and one in a group with fewer NeRF
    steps and disjoint disparities: each fit.json and each scene's triplets in the buffer show
    its own group's settings."""
    path = _job_with_groups(tmp_path, {"near": {
        "scenes": ["synth:near-room:room:3"],
        "nerf": {"fit": {"steps": 12}},
        "triplets": {"disparity_range": [12.0, 14.0]}}}, scenes=["synth:far-room:room"])
    ws = tmp_path / "ws"
    own = ["workers.triplets.disparity_range=[2.0,3.0]"]
    assert main(["run", str(path), "--local", "--workspace", str(ws), *sets([*SMALL, *own])]) == 0
    steps = {name: json.loads((ws / "scenes" / name / "fit.json").read_text())["steps"] for name in ("far-room", "near-room")}
    assert steps == {"far-room": 20, "near-room": 12}
    store = Store.open(str(ws / "buffers" / "tiny"), read_only=True)
    medians: dict[str, list[float]] = {}
    for slot in range(store.capacity):
        arrays, record = store.read_slot(slot)
        if record is None:
            continue
        seen = arrays["disparity"][arrays["disparity"] > 0]                 # pixels with a surface
        medians.setdefault(record["scene"], []).append(float(np.median(seen)))
    assert set(medians) == {"far-room", "near-room"}, medians
    assert all(m < 5.0 for m in medians["far-room"]), medians            # the job's 2-3 px
    assert all(m > 9.0 for m in medians["near-room"]), medians           # the group's 12-14 px
