"""The CUDA paths: a training step with AMP, a checkpoint written on the GPU and read on the CPU,
and a NeRF triplet rendered on the GPU against the CPU's. They run wherever CUDA exists and are
skipped elsewhere (the only skip a missing GPU allows)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from learner.config import AugmentConfig, TrainConfig
from test_losses import render_triplets, stack
from test_nerf import room_tiny
from test_train import CyclingSource

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    return stack(render_triplets(tmp_path_factory.mktemp("scene") / "room", n=2))


def test_an_amp_training_step_on_the_gpu_is_finite_and_its_checkpoint_reads_on_the_cpu(batch, tmp_path):
    from learner.models import load_checkpoint
    from learner.train import Learner
    config = TrainConfig(model="tiny", iters=4, batch_size=2, crop=(64, 128), steps=6, checkpoint_every=6,
                         log_every=1, image_every=0, device="cuda", amp=True, augment=AugmentConfig(enabled=False))
    learner = Learner(config, CyclingSource([batch]), tmp_path / "run")
    assert learner.device.type == "cuda"
    losses = [learner.step()["loss"] for _ in range(6)]
    learner.ensure_checkpoint()
    learner.close()
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
    model, _ = load_checkpoint(learner.latest_checkpoint())          # onto the CPU, weights only
    gpu = {k: v.float().cpu() for k, v in learner.model.state_dict().items()}
    assert all(torch.equal(v.float(), gpu[k]) for k, v in model.state_dict().items())
    left, right = (batch[k][:1].permute(0, 3, 1, 2).float() for k in ("center", "right"))   # [1,3,H,W]
    model.eval()
    learner.model.eval()
    with torch.no_grad():
        on_cpu = model(left, right, iters=4, final_only=True)[-1]                     # float32
        on_gpu = learner.model(left.cuda(), right.cuda(), iters=4, final_only=True)[-1].float().cpu()   # bf16 inside
    assert float((on_cpu - on_gpu).abs().mean()) < 0.1 + 0.05 * float(on_cpu.abs().mean())


def test_a_nerf_triplet_renders_alike_on_the_gpu_and_the_cpu(tmp_path):
    from factory.nerf.fit import fit_scene
    from factory.nerf.renderer import load_nerf
    from factory.scenes.synth import make_scene
    from factory.triplets.sampling import render_triplet
    scene = make_scene(tmp_path / "room", "room", layout="room", width=64, height=48, n_views=6)
    fit_scene(tmp_path / "room", room_tiny("fit.steps=20"), progress=False, device="cuda")
    frame = scene.frames[0]
    cpu, gpu = (render_triplet(load_nerf(tmp_path / "room", device=d), frame.K, frame.cam_from_world, 0.08, 48, 64)
                for d in ("cpu", "cuda"))
    for key in ("center", "disparity", "ao"):
        a, b = (np.asarray(r[key], dtype=np.float32) for r in (cpu, gpu))
        assert np.abs(a - b).mean() < 0.02 * max(1.0, float(np.abs(a).mean())), key
