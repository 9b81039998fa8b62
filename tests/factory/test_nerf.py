"""The per-scene NeRF: rays, encoders, fitting to a procedural scene with exact ground truth,
disparity accuracy, checkpoints, occupancy-grid rendering, and `nsf scene fit`."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from factory.errors import FactoryError
from factory.nerf import NerfConfig, fit_scene, load_nerf
from factory.nerf.config import EncoderConfig, OccupancyConfig
from factory.nerf.encoding import HashGrid, TensorVM
from factory.nerf.model import NerfModel, checkpoint_path, save_checkpoint
from factory.nerf.occupancy import OccupancyGrid
from factory.nerf.space import from_grid, inverse_spacing, ndc_frame, ndc_from_grid, ndc_to_grid, spacing, to_grid
from factory.nerf.space_model import resolve_space
from factory.nerf.volume_render import distortion_loss, image_rays, march_rays, render_rays
from factory.scenes.synth import load_depth, make_scene
from nsf.cli import main
from nsf.config import ConfigError, load, resolve_preset

W, H = 64, 48


def tiny(*overrides: str) -> NerfConfig:
    return load(NerfConfig, resolve_preset("tiny", "nerf"), list(overrides))


def room_tiny(*overrides: str) -> NerfConfig:
    """The tiny preset with the space model of a procedural room ("auto" resolved)."""
    return resolve_space(tiny(*overrides), "procedural")[0]


def test_rays_go_through_pixel_centres_with_unit_z():
    K = torch.tensor([[50.0, 0, 31.0], [0, 52.0, 22.5], [0, 0, 1]])
    R = torch.tensor(np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0], dtype=torch.float32)
    R = R * torch.sign(torch.det(R))
    cfw = torch.cat([R, torch.tensor([[0.1], [-0.2], [0.3]])], 1)
    o, d = image_rays(K, cfw, 4, 5)
    p = o + 2.0 * d                                                   # t = 2 along every ray
    cam = p @ cfw[:, :3].T + cfw[:, 3]
    assert torch.allclose(cam[:, 2], torch.full((20,), 2.0), atol=1e-5)     # t is z-depth
    uv = cam @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    v, u = torch.meshgrid(torch.arange(4) + 0.5, torch.arange(5) + 0.5, indexing="ij")
    assert torch.allclose(uv, torch.stack([u.reshape(-1), v.reshape(-1)], 1), atol=1e-4)


def test_contraction_fills_the_cube_and_inverts():
    x = torch.tensor([[0.3, -0.2, 0.1], [5.0, 1.0, -2.0], [100.0, 0.0, 0.0], [-0.9, 2.5, 0.0]])
    g = to_grid(x, 1.0, True)
    assert (g.abs() < 1).all()
    assert torch.allclose(g[0], x[0] / 2)                             # unchanged (scaled) inside
    assert torch.allclose(from_grid(g, 1.0, True), x, rtol=1e-4)
    t = torch.tensor([0.5, 1.0, 3.0, 100.0])
    assert torch.allclose(inverse_spacing(spacing(t, 1.0), 1.0), t, rtol=1e-5)


def _facing_row(n: int = 5) -> np.ndarray:
    """cam_from_world [n,3,4]: a row of cameras along x, turned a little apart, looking along +z."""
    out = []
    for i, x in enumerate(np.linspace(-0.2, 0.2, n)):
        a = np.radians(4.0 * (i - n // 2))
        R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
        out.append(np.concatenate([R, (-R @ np.array([x, 0.05 * i, 0.0]))[:, None]], 1))
    return np.stack(out)


def test_ndc_holds_every_view_and_inverts():
    """A forward-facing row of cameras: every point their pixels see from the near depth to
    far beyond the far one lands inside the NDC cube, grid z grows with depth (-1 at the near
    plane, towards 1 at infinity, linear in disparity along the reference axis), the map
    inverts, and points behind the cameras or before the near plane are outside."""
    cfw = _facing_row()
    K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
    Ks, hw = np.stack([K] * len(cfw)), np.array([[48, 64]] * len(cfw))
    ref, scale = (torch.tensor(a) for a in ndc_frame(cfw, Ks, hw, 0.5, 3.0))
    assert 0 < scale[2] <= 0.5                                        # the near plane before every camera's near
    for k in range(len(cfw)):
        o, d = image_rays(torch.tensor(K, dtype=torch.float32), torch.tensor(cfw[k], dtype=torch.float32), 48, 64)
        depths = torch.tensor([0.5, 0.8, 1.5, 3.0, 30.0, 1000.0])
        p = o[:, None] + depths[:, None] * d[:, None]                  # [P,6,3]
        g = ndc_to_grid(p, ref, scale)
        assert (g.abs() < 1).all()
        assert (g[..., 2].diff(dim=1) > 0).all()                       # deeper is further along grid z
        assert torch.allclose(ndc_from_grid(g[:, :4], ref, scale), p[:, :4], atol=1e-4)
    axis = ref[2, :3]                                                  # the reference camera's viewing direction
    centre = -ref[:, :3].T @ ref[:, 3]
    z = torch.tensor([scale[2], 2 * scale[2], 4 * scale[2]])
    g = ndc_to_grid(centre + z[:, None] * axis, ref, scale)
    assert torch.allclose(g[:, 2], torch.tensor([-1.0, 0.0, 0.5]), atol=1e-5)
    outside = ndc_to_grid(torch.stack([centre - axis, centre + 0.5 * scale[2] * axis]), ref, scale)
    assert (outside.abs() > 1).any(-1).all()


def test_an_ndc_checkpoint_carries_its_reference_and_renders_the_same(tmp_path):
    cfw = _facing_row()
    K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
    ndc = ndc_frame(cfw, np.stack([K] * 5), np.array([[48, 64]] * 5), 0.5, 3.0)
    torch.manual_seed(0)
    model = NerfModel(resolve_space(tiny("mlp.density_bias=1.0"), "forward")[0], 0.5, 3.0, ndc).eval()
    save_checkpoint(model, checkpoint_path(tmp_path), steps=1)
    again = load_nerf(tmp_path).model
    assert torch.equal(again.ndc_from_world, torch.tensor(ndc[0])) and torch.equal(again.ndc_scale, torch.tensor(ndc[1]))
    o, d = image_rays(torch.tensor(K, dtype=torch.float32), torch.tensor(cfw[2], dtype=torch.float32), 12, 16)
    a, b = march_rays(model, o, d, 0.5, 3.0), march_rays(again, o, d, 0.5, 3.0)
    assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["depth"], b["depth"]) and a["ao"].min() > 0.5
    with pytest.raises(FactoryError, match="reference camera"):
        NerfModel(model.config, 0.5, 3.0)


def test_encoders_are_continuous_and_differentiable():
    g = (torch.rand(64, 3) * 2 - 1).requires_grad_()
    for enc in (HashGrid(EncoderConfig(kind="hash", levels=4, log2_table_size=10, base_resolution=4,
                                       finest_resolution=32)),
                TensorVM(EncoderConfig(resolution=16, components=4)), TensorVM(EncoderConfig(resolution=16, components=4, vm=False))):
        with torch.no_grad():
            for p in enc.parameters():
                p.normal_()
        f = enc(g)
        assert f.shape == (64, enc.out_dim)
        near = enc(g + 1e-4)
        assert (f - near).abs().max() < 0.05 * f.abs().max()
        f.sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
        g.grad = None


def test_total_variation_is_zero_only_for_constant_grids():
    enc = TensorVM(EncoderConfig(resolution=8, components=2))
    assert enc.total_variation() > 0
    with torch.no_grad():
        enc.planes.fill_(0.3)
        enc.lines.fill_(-0.1)
    assert enc.total_variation() == 0


def test_total_variation_needs_the_tensorial_encoder(tmp_path):
    make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=16, height=12, texture_size=8)
    with pytest.raises(FactoryError, match="fit.tv"):
        fit_scene(tmp_path / "s", tiny("encoder.kind=hash", "fit.steps=1"), progress=False)


def test_distortion_loss_is_the_pairwise_sum_and_prefers_one_sharp_surface():
    S = 32
    u = ((torch.arange(S) + 0.5) / S).expand(1, S)
    w = torch.rand(1, S) / S
    brute = (w[0, :, None] * w[0, None, :] * (u[0, :, None] - u[0, None, :]).abs()).sum() + (w ** 2).sum() / (3 * S)
    assert torch.allclose(distortion_loss(w, u), brute, rtol=1e-5)
    sharp, spread, split = torch.zeros(3, 1, S)
    sharp[0, 10], spread[0, 5:15], split[0, [5, 25]] = 1.0, 0.1, 0.5
    assert distortion_loss(sharp, u) < distortion_loss(spread, u) < distortion_loss(split, u)


def test_distortion_loss_waits_for_its_share_of_the_budget(tmp_path):
    make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=16, height=12, texture_size=8)

    def fitted(*overrides):
        fit_scene(tmp_path / "s", tiny("fit.steps=6", "occupancy.enabled=false", *overrides), progress=False,
                  force=True)                                          # each replaces the last
        return torch.load(checkpoint_path(tmp_path / "s"), weights_only=True)["state"]

    off = fitted("fit.distortion=0")
    never = fitted("fit.distortion=0.5", "fit.distortion_from=1.0")
    late = fitted("fit.distortion=0.5", "fit.distortion_from=0.5")
    assert all(torch.equal(off[k], never[k]) for k in off)
    assert not all(torch.equal(off[k], late[k]) for k in off)


def test_hash_grid_levels_follow_the_growth_factor():
    enc = HashGrid(EncoderConfig(kind="hash", levels=5, log2_table_size=13, base_resolution=8, finest_resolution=128))
    assert enc.resolution.tolist() == [8, 16, 32, 64, 128]
    assert enc.dense.tolist() == [True, True, False, False, False]    # 17^3 < 8192 < 33^3


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_fit_reaches_25db_on_heldout_views(fitted_room):
    scene, report = fitted_room
    assert report.heldout_views == [0, 8, 16]
    assert report.heldout_psnr >= 25.0, report.heldout_psnr
    saved = json.loads((scene.root / "fit.json").read_text())
    for key in ("preset", "steps", "seconds", "psnr_curve", "heldout_psnr"):
        assert key in saved
    assert saved["preset"] == "tiny" and saved["psnr_curve"][-1]["step"] == saved["steps"]
    ckpt = torch.load(checkpoint_path(scene.root), weights_only=True)
    assert ckpt["config"]["preset"] == "tiny" and ckpt["steps"] == saved["steps"]


@pytest.mark.slow
@pytest.mark.parametrize("target_px", [10.0, 30.0, 60.0])
def test_rendered_disparity_matches_exact_disparity(fitted_room, target_px):
    """d = b fx / z from the NeRF's depth vs from the exact depth, at held-out poses, with b
    chosen so the exact median disparity is target_px."""
    scene, _ = fitted_room
    nerf = load_nerf(scene.root)
    errors = []
    for i in (8, 16):
        f = scene.frames[i]
        out = nerf.render_views(f.K[None], f.cam_from_world[None], f.height, f.width)
        z_true = torch.from_numpy(load_depth(scene.root, i)).double()
        fx = f.K[0, 0]
        b = target_px * float(z_true.median()) / fx
        d_true = b * fx / z_true
        d_nerf = b * fx / out["depth"][0].double()
        keep = out["ao"][0] >= 0.5
        assert keep.float().mean() > 0.95                           # a closed room: opaque everywhere
        errors.append((d_nerf - d_true)[keep].abs())
    err = torch.cat(errors).median()
    assert err < 0.5, f"median disparity error {err:.3f} px at {target_px} px"


@pytest.mark.slow
def test_the_spread_of_a_rays_depth_marks_the_wrong_labels(fitted_room):
    """At held-out poses of the fitted room (10 px median disparity), the fifth of the pixels
    whose disparity spreads most over the ray (b * fx * inverse_depth_std) holds labels several
    times as wrong, against the exact depth, as the other four fifths; AO, 1 nearly everywhere in
    a closed room, cannot tell them apart."""
    scene, _ = fitted_room
    nerf = load_nerf(scene.root)
    errors, spreads = [], []
    for i in fitted_room[1].heldout_views:
        f = scene.frames[i]
        out = nerf.render_views(f.K[None], f.cam_from_world[None], f.height, f.width)
        z_true = torch.from_numpy(load_depth(scene.root, i)).double()
        bfx = 10.0 * float(z_true.median())                           # b * fx for a 10 px median disparity
        errors.append((bfx / out["depth"][0].double() - bfx / z_true).abs().flatten())
        spreads.append(bfx * out["inverse_depth_std"][0].double().flatten())
    error, spread = torch.cat(errors), torch.cat(spreads)
    wide = spread > spread.quantile(0.8)
    ratio = float(error[wide].mean() / error[~wide].mean())
    print(f"mean label error: widest fifth {float(error[wide].mean()):.3f} px, rest {float(error[~wide].mean()):.3f} px")
    assert ratio > 3.0, ratio
    assert float(spread.median()) < 0.5                               # most labels: one thin surface


@pytest.mark.slow
def test_checkpoint_reload_renders_the_identical_image(fitted_room, tmp_path):
    scene, _ = fitted_room
    first = load_nerf(scene.root)
    f = scene.frames[8]
    a = first.render_views(f.K[None], f.cam_from_world[None], H, W)
    save_checkpoint(first.model, checkpoint_path(tmp_path), steps=1)
    again = load_nerf(tmp_path)
    b = again.render_views(f.K[None], f.cam_from_world[None], H, W)
    for key in ("rgb", "depth", "ao", "inverse_depth_std"):
        assert torch.equal(a[key], b[key])
    assert a["rgb"].dtype == torch.float32 and a["rgb"].shape == (1, H, W, 3)


def spread_of(rendered: dict) -> torch.Tensor:
    """inverse_depth_std [R] from render_rays' weights [R,S] and z-depths t [R,S], in float64."""
    w, t = rendered["weights"].double(), rendered["t"].double()
    ao = w.sum(1).clamp_min(1e-6)
    mean = (w / t).sum(1) / ao
    return ((w / t ** 2).sum(1) / ao - mean ** 2).clamp_min(0).sqrt().float()


def view_rays(scene, i: int):
    """All pixel rays of view i -> (origins, dirs) [H*W,3]."""
    f = scene.frames[i]
    return image_rays(torch.tensor(f.K, dtype=torch.float32), torch.tensor(f.cam_from_world, dtype=torch.float32), H, W)


@pytest.mark.slow
def test_occupancy_grid_render_matches_dense_with_fewer_samples(fitted_room):
    scene, _ = fitted_room
    model = load_nerf(scene.root).model
    o, d = view_rays(scene, 16)
    grid = march_rays(model, o, d, scene.near, scene.far, use_grid=True)
    dense = march_rays(model, o, d, scene.near, scene.far, use_grid=False)
    mse = float(((grid["rgb"] - dense["rgb"]) ** 2).mean())
    assert -10 * np.log10(mse + 1e-12) > 35
    # the grid skips cells below the opacity threshold: with the TV prior's smooth density that
    # is the faint fog in front of surfaces (cells the fit itself skipped), ~0.4% of the depth
    assert ((grid["depth"] - dense["depth"]).abs() / dense["depth"]).median() < 0.01
    assert grid["evaluated"] < dense["evaluated"]


@pytest.mark.slow
def test_early_ray_termination_matches_the_full_quadrature(fitted_room):
    """march_rays (front to back, stopping opaque rays) vs render_rays (every sample)."""
    scene, _ = fitted_room
    model = load_nerf(scene.root).model
    o, d = view_rays(scene, 8)
    with torch.no_grad():
        full = render_rays(model, o, d, scene.near, scene.far, use_grid=False)
    marched = march_rays(model, o, d, scene.near, scene.far, use_grid=False)
    assert (marched["rgb"] - full["rgb"]).abs().max() < 2e-3
    assert (marched["ao"] - full["ao"]).abs().max() < 2e-3
    assert (marched["depth"] - full["depth"]).abs().max() < 2e-3 * scene.far
    assert (marched["inverse_depth_std"] - spread_of(full)).abs().max() < 2e-3 / scene.near
    assert marched["evaluated"] < 0.8 * full["evaluated"]             # a closed room: rays stop at the walls


@pytest.mark.parametrize("space", ["procedural", "inward", "forward"])
def test_marching_matches_the_full_quadrature_within_its_tolerance(space):
    """march_rays, in steps that lengthen as rays stop, against render_rays on every sample: an
    unfitted field dense enough (density_bias 3) to stop a ray within a few tenths of a scene
    unit, with a view-dependent colour, behind an occupancy grid holding a ball, so that the
    rays through the ball stop and the others march on; contracted space (inward), the
    camera's NDC (forward) and a bounded cube (procedural)."""
    torch.manual_seed(0)
    K = torch.tensor([[40.0, 0, 16.0], [0, 40.0, 12.0], [0, 0, 1]])
    cfw = torch.tensor([[1.0, 0, 0, 0.1], [0, 1, 0, -0.05], [0, 0, 1, 2.5]])
    config = resolve_space(tiny("mlp.density_bias=3.0", "mlp.dir_frequencies=2"), space)[0]
    ndc = ndc_frame(cfw[None].numpy(), K[None].numpy(), np.array([[24, 32]]), 0.5, 4.0) if space == "forward" else None
    model = NerfModel(config, 0.5, 4.0, ndc)
    model.grid.refresh(lambda g: torch.where(g.norm(dim=-1) < 0.5, 100.0, 0.0), model.render_step())
    o, d = image_rays(K, cfw, 24, 32)
    with torch.no_grad():
        full = render_rays(model, o, d, 0.5, 4.0)
    marched = march_rays(model, o, d, 0.5, 4.0, segment=4, block=512)
    samples = full["weights"].shape[1]
    tolerance = 1e-4 + samples * 1e-5                            # min_transmittance + S * min_weight
    assert (marched["rgb"] - full["rgb"]).abs().max() < tolerance
    assert (marched["ao"] - full["ao"]).abs().max() < tolerance
    t_far = 4.0 if space == "procedural" else 1000.0
    assert (marched["depth"] - full["depth"]).abs().max() < tolerance * t_far
    full_spread = spread_of(full)
    assert (marched["inverse_depth_std"] - full_spread).abs().max() < 1e-3 / 0.5   # 1/near: the inverse depth's scale
    stops = (full["weights"].cumsum(1) < 1 - 1e-4).sum(1)         # samples before each ray is opaque
    assert (stops < samples).float().mean() > 0.05 and (stops == samples).float().mean() > 0.05
    assert marched["evaluated"] < 0.8 * full["evaluated"]


def test_occupancy_grid_forgets_density_that_is_gone():
    """Every update decays all cells, so cells whose density vanished become empty; refresh
    marks exactly the cells that hold density now."""
    grid = OccupancyGrid(OccupancyConfig(resolution=8, threshold=0.01, ema=0.5, cells_per_update=0.25))
    full = lambda g: torch.full((len(g),), 100.0)                     # noqa: E731
    ball = lambda g: torch.where(g.norm(dim=-1) < 0.5, 100.0, 0.0)     # noqa: E731
    assert grid.occupied(torch.rand(16, 3) * 2 - 1).all()              # before any update: all occupied
    assert grid.update(full, 0.01) == 1.0
    for _ in range(30):
        fraction = grid.update(ball, 0.01)
    assert fraction < 0.2
    assert not grid.occupied(torch.tensor([[0.9, 0.9, 0.9]])).any()
    grid.refresh(ball, 0.01)
    centres = (torch.stack(torch.meshgrid(*[torch.arange(8)] * 3, indexing="ij"), -1).view(-1, 3) + 0.5) / 4 - 1
    occupied = grid.occupied(centres)
    assert occupied[centres.norm(dim=-1) < 0.3].all() and not occupied[centres.norm(dim=-1) > 0.8].any()


def test_cli_fit_writes_checkpoint_and_report(tmp_path, capsys):
    ws = str(tmp_path)
    make_scene(tmp_path / "scenes" / "s", "s", n_views=4, width=24, height=16, seed=2)
    small = ["--set", "fit.batch_rays=64", "--set", "fit.samples_per_batch=4096", "--set", "render.render_samples=64"]
    assert main(["--workspace", ws, "scene", "fit", "s", "--preset", "tiny", "--steps", "8", *small,
                 "--set", "occupancy.warmup_steps=4", "--set", "occupancy.update_every=4", "--device", "cpu"]) == 0
    assert "held-out PSNR" in capsys.readouterr().out
    report = json.loads((tmp_path / "scenes" / "s" / "fit.json").read_text())
    assert report["steps"] == 8 and report["heldout_views"] == [0] and report["heldout_psnr"] > 0
    first = load_nerf(tmp_path / "scenes" / "s")
    assert main(["--workspace", ws, "scene", "fit", "s", "--preset", "tiny", "--steps", "4", *small,
                 "--set", "fit.seed=1", "--force"]) == 0                  # replaces it, better or not
    assert load_nerf(tmp_path / "scenes" / "s").version != first.version
    assert main(["--workspace", ws, "scene", "fit", "s", "--preset", "tiny", "--steps", "100000", "--seconds", "0.5",
                 *small, "--set", "fit.min_steps=1", "--force"]) == 0           # the time budget ends the fit
    report = json.loads((tmp_path / "scenes" / "s" / "fit.json").read_text())
    assert 0 < report["steps"] < 100000 and report["psnr_curve"][-1]["step"] == report["steps"]
    assert report["budget"]["max_seconds"] == 0.5 and torch.load(checkpoint_path(tmp_path / "scenes" / "s"), weights_only=True)["steps"] == report["steps"]
    assert main(["--workspace", ws, "scene", "fit", "nope", "--preset", "tiny"]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["--workspace", ws, "scene", "fit", "s", "--preset", "huge"]) == 2
    assert main(["--workspace", ws, "scene", "fit", "s", "--preset", "tiny", "--set", "encoder.kind=mlp"]) == 2
    assert "encoder.kind" in capsys.readouterr().err


def test_missing_or_foreign_checkpoint_is_a_factory_error(tmp_path):
    with pytest.raises(FactoryError, match="scene fit"):
        load_nerf(tmp_path)
    checkpoint_path(tmp_path).parent.mkdir(parents=True)
    torch.save({"weights": torch.zeros(2)}, checkpoint_path(tmp_path))
    with pytest.raises(FactoryError, match="not an NS-Factory NeRF"):
        load_nerf(tmp_path)


def test_weights_that_do_not_fit_their_config_are_a_factory_error(tmp_path, capsys):
    model = NerfModel(room_tiny("mlp.hidden=24"), 0.1, 2.0)
    path = save_checkpoint(model, checkpoint_path(tmp_path), steps=3)
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["mlp"]["hidden"] = 16                  # an edited config: the weights are 24 wide
    torch.save(ckpt, path)
    with pytest.raises(FactoryError, match=r"weights do not match its own config .*refit with `nsf scene fit`"):
        load_nerf(tmp_path)


def test_a_field_section_is_an_unknown_key_and_a_checkpoint_with_one_is_refused(tmp_path):
    # `field` was the mlp section's name before any release: no shim reads it
    with pytest.raises(ConfigError, match=r"^--set field.hidden=8: field: unknown key \(known: encoder, fit, mlp, "):
        tiny("field.hidden=8")
    path = save_checkpoint(NerfModel(room_tiny(), 0.1, 2.0), checkpoint_path(tmp_path), steps=3)
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["field"] = ckpt["config"].pop("mlp")
    torch.save(ckpt, path)
    with pytest.raises(FactoryError, match=r"NeRF checkpoint from another NS-Factory version \(its config: field: "
                                           r"unknown key .*\); refit with `nsf scene fit`$"):
        load_nerf(tmp_path)


def test_model_state_is_plain_tensors():
    model = NerfModel(room_tiny(), 0.1, 2.0)
    assert all(isinstance(v, torch.Tensor) for v in model.state_dict().values())


def test_resampling_the_tensorial_grid_keeps_its_function():
    g = torch.rand(256, 3) * 2 - 1
    for vm in (True, False):
        enc = TensorVM(EncoderConfig(resolution=8, components=3, vm=vm))
        before = enc(g)
        enc.resample(15)                       # 7 -> 14 intervals: every old cell split in two
        assert enc.resolution == 15 and enc.planes.shape == (3, 3, 15, 15)
        assert enc.planes.is_contiguous(memory_format=torch.channels_last)
        assert torch.allclose(enc(g), before, atol=1e-5)
        assert all(isinstance(p, torch.nn.Parameter) for p in enc.parameters())


def test_a_coarse_to_fine_fit_grows_its_grid_on_schedule(tmp_path):
    make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=16, height=12, texture_size=8)
    report = fit_scene(tmp_path / "s", tiny("fit.steps=10", "fit.grow_from=24", "fit.grow_at=[0.3,0.6]"), progress=False)
    assert report.grid_growth == [{"step": 0, "resolution": 24}, {"step": 3, "resolution": 48},
                                     {"step": 6, "resolution": 96}]
    model = load_nerf(tmp_path / "s").model
    assert model.field.encoder.resolution == model.config.encoder.resolution == 96
    assert np.isfinite(report.psnr_curve[-1]["train_psnr"])


def test_a_fit_that_ends_before_its_last_growth_saves_the_full_grid(tmp_path):
    make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=16, height=12, texture_size=8)
    # a wall budget: fitting stops one mean step before the budget's end, short of 0.999 of it
    report = fit_scene(tmp_path / "s", tiny("fit.steps=1000000", "fit.max_seconds=3", "fit.grow_from=32",
                                            "fit.grow_at=[0.999]", "fit.min_steps=1"), progress=False)
    assert report.grid_growth == [{"step": 0, "resolution": 32}, {"step": report.steps, "resolution": 96}]
    state = torch.load(checkpoint_path(tmp_path / "s"), weights_only=True)["state"]
    assert state["field.encoder.planes"].shape[-2:] == (96, 96)
    assert load_nerf(tmp_path / "s").model.field.encoder.resolution == 96


@pytest.mark.parametrize("overrides, named", [
    (("fit.grow_from=96", "fit.grow_at=[0.5]"), "below encoder.resolution=96"),
    (("fit.grow_from=24",), "fit.grow_at=[]"),
    (("fit.grow_from=24", "fit.grow_at=[0.5,0.2]"), "increasing fractions"),
    (("fit.grow_from=24", "fit.grow_at=[0.5]", "encoder.kind=hash", "fit.tv=0"), "encoder.kind=tensorf"),
])
def test_a_bad_growth_schedule_is_a_factory_error(tmp_path, overrides, named):
    make_scene(tmp_path / "s", "s", layout="room", n_views=4, width=16, height=12, texture_size=8)
    with pytest.raises(FactoryError, match=re.escape(named)):
        fit_scene(tmp_path / "s", tiny("fit.steps=1", *overrides), progress=False)
    assert not checkpoint_path(tmp_path / "s").exists()
