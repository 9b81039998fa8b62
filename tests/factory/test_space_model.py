"""The NeRF's space model chosen per scene (factory/nerf/space_model.py): the capture kind read off
the poses and recorded by `nsf scene add`, the "auto" settings it decides at fit time, and the
user's own settings winning over it."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import require_data

from factory.errors import FactoryError
from factory.nerf import NerfConfig
from factory.nerf.model import NerfModel
from factory.nerf.space_model import SPACE, capture_kind, kind_from_poses, resolve_space, view_spread_deg
from factory.scenes.synth import make_scene
from nsf.cli import main
from nsf.config import load, resolve_preset


def _looking_at(centres: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam_from_world [N,3,4] of cameras at `centres` [N,3] looking at `target` (y down)."""
    out = []
    for c in centres:
        z = (target - c) / np.linalg.norm(target - c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])                     # rows: camera axes in the world
        out.append(np.concatenate([R, (-R @ c)[:, None]], axis=1))
    return np.stack(out)


def test_the_kind_is_read_off_the_viewing_directions():
    line = np.stack([np.linspace(-1, 1, 9), np.zeros(9), np.zeros(9)], axis=1)
    forward = _looking_at(line, np.array([0.0, 0.0, 10.0]))           # a row of cameras facing one way
    assert view_spread_deg(forward) == pytest.approx(np.degrees(np.arctan(1 / 10)), abs=0.01)
    assert kind_from_poses(forward)["kind"] == "forward"
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.stack([3 * np.cos(angles), np.zeros(12), 3 * np.sin(angles)], axis=1)
    around = _looking_at(ring, np.zeros(3))                            # a 360 walk around an object
    assert view_spread_deg(around) == pytest.approx(180.0, abs=1e-6)
    assert kind_from_poses(around)["kind"] == "inward"


def test_auto_settings_take_the_kinds_space_and_explicit_ones_stay():
    tiny = load(NerfConfig, resolve_preset("tiny", "nerf"))
    assert (tiny.render.contraction, tiny.render.bound, tiny.render.background) == ("auto", "auto", "auto")
    for kind, space in SPACE.items():
        config, record = resolve_space(tiny, kind)
        assert (config.render.contraction, config.render.bound, config.render.background) == (
            space["contraction"], space["bound"], space["background"])
        assert config.encoder.resolution == 96                             # tiny's own grid is kept
        assert record == {"kind": kind, **space, "resolution": 96, "grow_from": 0, "distortion": 0.01, "depth": 0.0,
                          "exposure": False, "auto": ["contraction", "bound", "background"]}
    cpu = load(NerfConfig, resolve_preset("cpu", "nerf"))                # its grid follows the kind too
    for kind, cells, coarse, distortion, depth, exposure in (("procedural", 128, 0, 0.01, 0.0, False),
                                                             ("forward", 256, 64, 0.01, 0.0, False),
                                                             ("inward", 256, 0, 0.05, 0.1, True)):
        config, record = resolve_space(cpu, kind)
        assert config.fit.exposure is record["exposure"] is exposure and "exposure" in record["auto"]
        assert config.fit.distortion == record["distortion"] == distortion and "distortion" in record["auto"]
        assert config.fit.depth == record["depth"] == depth and "depth" in record["auto"]
        assert config.encoder.resolution == record["resolution"] == cells and "resolution" in record["auto"]
        assert config.fit.grow_from == record["grow_from"] == coarse and "grow_from" in record["auto"]
    mine = load(NerfConfig, resolve_preset("tiny", "nerf"), ["render.contraction=false"])
    config, record = resolve_space(mine, "forward")
    assert (config.render.contraction, config.render.bound, config.render.background) == (False, 1.0, "black")
    assert record["auto"] == ["bound", "background"]
    gpu = load(NerfConfig, resolve_preset("gpu", "nerf"))                # a preset's own choice is kept
    assert resolve_space(gpu, "procedural")[0].render == gpu.render
    with pytest.raises(FactoryError, match="auto is decided per scene"):
        NerfModel(tiny, 0.1, 2.0)
    with pytest.raises(FactoryError, match="capture kind 'indoor': unknown"):
        resolve_space(tiny, "indoor")


def test_a_synth_scene_is_procedural_and_an_added_one_records_its_kind(tmp_path, capsys):
    root = tmp_path / "ws" / "scenes" / "room"
    make_scene(root, "room", layout="room", n_views=6, width=48, height=32)
    assert capture_kind(root) == {"kind": "procedural", "decided_by": "synth.json"}
    llff = require_data("scenes", "fern")
    ws = str(tmp_path / "ws")
    assert main(["--workspace", ws, "scene", "add", str(llff), "--name", "fern"]) == 0
    assert "capture kind forward, view spread 10 deg" in capsys.readouterr().out
    recorded = capture_kind(tmp_path / "ws" / "scenes" / "fern")
    assert (recorded["kind"], recorded["decided_by"]) == ("forward", "scene.json")
    assert recorded["view_spread_deg"] == pytest.approx(9.5, abs=0.1)
    # --kind says what a capture is when its poses would say otherwise (e.g. rendered rooms)
    assert main(["--workspace", ws, "scene", "add", str(llff), "--name", "fern2", "--kind", "procedural"]) == 0
    assert capture_kind(tmp_path / "ws" / "scenes" / "fern2")["kind"] == "procedural"
    with pytest.raises(SystemExit) as usage:                          # argparse's usage error, one line
        main(["--workspace", ws, "scene", "add", str(llff), "--name", "x", "--kind", "indoor"])
    assert usage.value.code == 2 and "argument --kind: invalid choice" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_scene_add_and_fit_pick_the_space_of_real_captures_and_a_set_wins(tmp_path, capsys):
    ws = str(tmp_path / "ws")
    fit = ["--preset", "tiny", "--steps", "2"]
    expect = {"fern": ("forward", "ndc", "NDC space", "black"),
              "fountain-P11": ("inward", True, "contracted space, bound 1", "dir")}
    for name, (kind, contraction, text, background) in expect.items():
        assert main(["--workspace", ws, "scene", "add", str(require_data("scenes", name)), "--name", name]) == 0
        assert main(["--workspace", ws, "scene", "fit", name, *fit]) == 0
        assert f"{kind} capture ({text}, {background} background)" in capsys.readouterr().out
        space = json.loads((tmp_path / "ws" / "scenes" / name / "fit.json").read_text())["space"]
        assert space["kind"] == kind
        assert (space["contraction"], space["bound"], space["background"]) == (contraction, 1.0, background)
        assert space["auto"] == ["contraction", "bound", "background"] and space["decided_by"] == "scene.json"
        assert ("ndc" in space) == (contraction == "ndc")
    # the user's --set wins over the kind; the NeRF renders with what fit.json says
    assert main(["--workspace", ws, "scene", "fit", "fern", *fit, "--set", "render.contraction=false", "--force"]) == 0
    space = json.loads((tmp_path / "ws" / "scenes" / "fern" / "fit.json").read_text())["space"]
    assert (space["contraction"], space["auto"]) == (False, ["bound", "background"])
    from factory.nerf import load_nerf
    assert load_nerf(tmp_path / "ws" / "scenes" / "fern").model.config.render.contraction is False
