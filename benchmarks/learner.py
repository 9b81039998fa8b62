"""Learner benchmark: training steps/s and peak memory, and the streaming efficiency.

Prints one JSON line. Streaming efficiency = steps/s drawing batches from a live Zarr buffer
that a writer thread keeps filling (Reader with prefetch) / steps/s on one batch kept in memory,
measured in the same run, in alternating (ABBA) blocks so machine load hits both alike (goal >= 0.9).
The writer runs in this process (it shares the CPU with the learner: the harsh case) at
--writes-per-step records per learner step, paced from the warm-up speed; it keeps writing
during the memory blocks too, so both see the same CPU load. On a shared machine wall-clock
figures follow other processes' load; ``streaming_efficiency_cpu`` compares the training
thread's CPU seconds per step (plus its data waits) instead, which that load does not move.
Sizes are WIDTHxHEIGHT. Optionally (--inference-size WxH) the milliseconds of one inference at --inference-iters.

Settings (``settings`` in the JSON, --settings to choose): the same in-memory training step under
variants, each its own Learner from the same seed, timed in rotating order in the same run
(--blocks blocks of --steps steps each), with the loss of every step so the curves can be compared
with the baseline's (``loss_max_rel_diff``): ``baseline`` (1 intra-op thread), ``threads-2``,
``channels-last`` (the model's weights, hence its activations, channels-last), ``corr-lean`` (the
lean correlation lookup instead of all-pairs) and, opt-in, ``compile`` (torch.compile of the
model; its first step, the compilation, is ``first_step_s``). ``cpu_bf16`` says whether this CPU
has native bfloat16 (oneDNN's check); the model's bfloat16 autocast stays CUDA-only
(RAFTStereoConfig.mixed_precision), so it is not a setting here.

    .venv/bin/python benchmarks/learner.py                       # CPU: tiny, 256x128, batch 2
    .venv/bin/python benchmarks/learner.py --settings baseline,compile --steps 3
    .venv/bin/python benchmarks/learner.py --preset raft-stereo --crop 768x384 --steps 20 \\
        --inference-size 736x496 --device cuda                   # GPU figures
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from buffer import BufferConfig, Coordinator, Store, Writer  # noqa: E402
from learner.config import AugmentConfig, TrainConfig  # noqa: E402
from learner.train import Learner  # noqa: E402
from nsf.job.parts import open_learner_source  # noqa: E402
from nsf.sizes import format_size, parse_size  # noqa: E402


def render_records(root: Path, n: int, height: int, width: int) -> list[dict]:
    """n exact procedural triplets (the factory's ray caster) at the buffer's sample size."""
    from factory.scenes.synth import SynthRenderer, make_scene
    from factory.triplets.sampling import render_triplet
    scene = make_scene(root / "scene", "bench", width=width, height=height, n_views=max(3, n))
    renderer = SynthRenderer.from_scene(root / "scene")
    return [dict(r, meta=dict(r["meta"], scene="bench"))
            for r in (render_triplet(renderer, f.K, f.cam_from_world, 0.08, height, width) for f in scene.frames[:n])]


class MemorySource:
    """The same batch on every call."""

    def __init__(self, batch: dict):
        self.batch = batch

    def next_batch(self, timeout=None) -> dict:
        return self.batch


def writer_loop(writer: Writer, records: list[dict], rate: float, stop: threading.Event, counter: list) -> None:
    """Write records round-robin at `rate` per second (0 = as fast as possible) until `stop`."""
    i = 0
    next_time = time.perf_counter()
    while not stop.is_set():
        if writer.write(records[i % len(records)], timeout=1.0) is not None:
            counter[0] += 1
        i += 1
        if rate > 0:
            next_time += 1.0 / rate
            stop.wait(max(0.0, next_time - time.perf_counter()))


def timed_steps(learner: Learner, steps: int) -> tuple[float, float, float]:
    """(wall seconds, this thread's CPU seconds, summed data-wait seconds) of `steps` steps."""
    wait = 0.0
    start, cpu = time.perf_counter(), time.thread_time()
    for _ in range(steps):
        wait += learner.step()["data_wait_s"]
    return time.perf_counter() - start, time.thread_time() - cpu, wait


SETTINGS = ("baseline", "threads-2", "channels-last", "corr-lean", "compile")
DEFAULT_SETTINGS = "baseline,threads-2,channels-last,corr-lean"


def setting_learner(name: str, config: TrainConfig, batch: dict, run_dir: Path) -> Learner:
    """A Learner on the in-memory batch with setting `name` applied to its model."""
    learner = Learner(config, MemorySource(batch), run_dir)
    model = learner.model
    if name == "channels-last":
        model.to(memory_format=torch.channels_last)
    elif name == "corr-lean":              # the lookup has no weights: the config picks it per forward
        model.config = dataclasses.replace(model.config, corr="lean")
    elif name == "compile":
        learner.model = torch.compile(model)
    return learner


def compare_settings(names: list[str], config: TrainConfig, batch: dict, root: Path,
                     steps: int, blocks: int) -> dict:
    """{setting: figures}: steps/s, CPU s per step, first (warm-up) step seconds, the loss curve's
    largest relative difference from the baseline's (same seed, same batch)."""
    learners, first, losses = {}, {}, {}
    for name in names:
        torch.set_num_threads(2 if name == "threads-2" else 1)
        learners[name] = setting_learner(name, config, batch, root / f"run-{name}")
        start = time.perf_counter()
        losses[name] = [learners[name].step()["loss"]]
        first[name] = time.perf_counter() - start
    wall, cpu = dict.fromkeys(names, 0.0), dict.fromkeys(names, 0.0)
    for block in range(blocks):             # rotating order: drifts in machine load hit every setting
        for name in names[block % len(names):] + names[:block % len(names)]:
            torch.set_num_threads(2 if name == "threads-2" else 1)
            start, cpu_start = time.perf_counter(), time.process_time()
            losses[name] += [learners[name].step()["loss"] for _ in range(steps)]
            wall[name] += time.perf_counter() - start
            cpu[name] += time.process_time() - cpu_start
    torch.set_num_threads(1)
    base = losses.get("baseline")
    result = {}
    for name in names:
        figures = {"steps_per_s": round(steps * blocks / wall[name], 4),
                   "cpu_s_per_step": round(cpu[name] / (steps * blocks), 3),
                   "first_step_s": round(first[name], 2), "loss_last": round(losses[name][-1], 5)}
        if base is not None:
            figures["loss_max_rel_diff"] = float(f"{max(abs(a - b) / abs(b) for a, b in zip(losses[name], base)):.3g}")
        result[name] = figures
        learners[name].close()
    if base is not None:
        result["ratios_to_baseline"] = {n: round(result[n]["steps_per_s"] / result["baseline"]["steps_per_s"], 3)
                                        for n in names if n != "baseline"}
    return result


def cpu_bf16() -> bool:
    """Whether this CPU runs bfloat16 natively (AVX512-BF16 / AMX), as oneDNN reports it."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def inference_ms(model: torch.nn.Module, hw: tuple[int, int], iters: int, device: torch.device, repeats: int) -> float:
    model.eval()
    pair = torch.rand(2, 1, 3, *hw, device=device) * 255          # [2,1,3,H,W]
    with torch.no_grad():
        model(pair[0], pair[1], iters=iters, final_only=True)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        for _ in range(repeats):
            model(pair[0], pair[1], iters=iters, final_only=True)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
    model.train()
    return 1000 * (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--crop", dest="crop_hw", type=parse_size, default=(128, 256), metavar="WxH")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--iters", type=int, default=None, help="GRU iterations (default: the preset's train_iters)")
    parser.add_argument("--steps", type=int, default=5, help="steps per timed block")
    parser.add_argument("--blocks", type=int, default=4, help="memory/stream block pairs, in ABBA order")
    parser.add_argument("--writes-per-step", type=float, default=1.0,
                        help="writer records per learner step, paced from the warm-up speed (0 = unthrottled)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-amp", action="store_true")
    parser.add_argument("--inference-size", dest="inference_hw", type=parse_size, default=None, metavar="WxH")
    parser.add_argument("--inference-iters", type=int, default=32)
    parser.add_argument("--settings", default=DEFAULT_SETTINGS,
                        help=f"comma-separated, of {', '.join(SETTINGS)} ('' = none; CPU only)")
    args = parser.parse_args()
    settings = [name for name in args.settings.split(",") if name]
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        parser.error(f"unknown settings {unknown}: choose from {', '.join(SETTINGS)}")

    from learner.models import MODEL_CONFIGS
    height, width = args.crop_hw
    iters = args.iters or MODEL_CONFIGS[args.preset].train_iters
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        records = render_records(tmp, 4, height, width)
        url = str(tmp / "buffer")
        store = Store.create(url, capacity=32, height=height, width=width)
        coordinator = Coordinator(BufferConfig(url=url, capacity=32, height=height, width=width,
                                               min_fill=args.batch, samples_per_insert=0.0), store=store)
        writer = Writer(store, coordinator)
        for rec in records:
            writer.write(rec)
        source = open_learner_source(store, coordinator, args.batch, prefetch=2)
        batch = source.next_batch(timeout=60)
        config = TrainConfig(model=args.preset, iters=iters, batch_size=args.batch, crop=(height, width),
                             steps=10 ** 6, checkpoint_every=10 ** 6, log_every=10 ** 6, image_every=0,
                             device=args.device, amp=not args.no_amp, augment=AugmentConfig(eraser_size=(16, 32)))
        memory = Learner(config, MemorySource(batch), tmp / "run-memory")
        stream = Learner(config, source, tmp / "run-stream")
        device = memory.device
        timed_steps(memory, 1)                       # warm-up (allocator, kernels)
        warm_s = timed_steps(memory, 2)[0] / 2
        timed_steps(stream, 2)
        write_rate = args.writes_per_step / warm_s
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        stop, written = threading.Event(), [0]
        thread = threading.Thread(target=writer_loop, args=(writer, records, write_rate, stop, written), daemon=True)
        thread.start()
        totals = {"memory": [0.0, 0.0, 0.0], "stream": [0.0, 0.0, 0.0]}   # wall, cpu, wait
        for block in range(args.blocks):            # ABBA order: drifts in machine load cancel
            for name in (("memory", "stream") if block % 2 == 0 else ("stream", "memory")):
                figures = timed_steps(memory if name == "memory" else stream, args.steps)
                totals[name] = [a + b for a, b in zip(totals[name], figures)]
        stop.set()
        thread.join()
        n = args.steps * args.blocks
        result = {
            "benchmark": "learner", "preset": args.preset, "crop": [height, width], "batch": args.batch,
            "iters": iters, "device": str(device), "amp": config.amp and device.type == "cuda",
            "threads": torch.get_num_threads(),
            "steps_per_s_memory": round(n / totals["memory"][0], 4),
            "steps_per_s_stream": round(n / totals["stream"][0], 4),
            "streaming_efficiency": round(totals["memory"][0] / totals["stream"][0], 4),
            # load-independent variant: the training thread's CPU time (+ its data waits)
            "streaming_efficiency_cpu": round(totals["memory"][1] / (totals["stream"][1] + totals["stream"][2]), 4),
            "cpu_s_per_step_memory": round(totals["memory"][1] / n, 4),
            "stream_data_wait_s_per_step": round(totals["stream"][2] / n, 5),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "records_written": written[0], "writes_per_s": round(write_rate, 3),
            "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        }
        if device.type == "cuda":
            result["peak_gpu_mib"] = round(torch.cuda.max_memory_allocated(device) / 2 ** 20, 1)
            result["gpu"] = torch.cuda.get_device_name(device)
        if settings and device.type == "cpu":
            result["cpu_bf16"] = cpu_bf16()
            result["settings"] = compare_settings(settings, config, batch, tmp, args.steps, args.blocks)
            result["load_average_1min_end"] = round(os.getloadavg()[0], 2)
        if args.inference_hw:
            result["inference_size"] = format_size(args.inference_hw)
            result["inference_iters"] = args.inference_iters
            result["inference_ms"] = round(inference_ms(memory.model, args.inference_hw,
                                                        args.inference_iters, device, repeats=3), 2)
        source.close()
        coordinator.close()
        memory.close()
        stream.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
