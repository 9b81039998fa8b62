"""benchmarks/nerf.py's --real command line: the scenes it fits and its one-line refusals."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "nerf.py"


def _nerf_benchmark():
    spec = importlib.util.spec_from_file_location("nerf_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_real_mode_takes_all_ten_captures_or_a_subset_and_refuses_unknown_ones(capsys):
    bench = _nerf_benchmark()
    args = bench.parse_args(["--real"])
    assert args.scenes == ["fern", "fox", "fountain-P11", "entry-P10", "castle-P19", "castle-P30",
                           "gold-cape", "ultraman", "stitch", "snow-miku"]
    assert (args.budget, args.sheets, args.set, args.workspace, args.jobs) == (300.0, None, [], None, 1)
    assert bench.parse_args(["--real", "--jobs", "2"]).jobs == 2
    args = bench.parse_args(["--real", "--set", "encoder.resolution=256", "--set", "fit.tv=0.05"])
    assert args.set == ["encoder.resolution=256", "fit.tv=0.05"]
    args = bench.parse_args(["--real", "--scenes", "fox,castle-P19", "--budget", "5", "--sheets", "out"])
    assert (args.scenes, args.budget, args.sheets) == (["fox", "castle-P19"], 5.0, "out")
    for argv, message in ((["--real", "--scenes", "fern,ferns"], "--scenes ferns: use some of fern,fox,"),
                          (["--real", "--budget", "0"], "--budget 0: give a positive number of seconds"),
                          (["--real", "--jobs", "0"], "--jobs 0: give a number of processes, 1 or more"),
                          (["--real", "--set", "encoder.resolutoin=256"], "--set encoder.resolutoin=256: unknown key")):
        with pytest.raises(SystemExit) as usage:
            bench.parse_args(argv)
        last = capsys.readouterr().err.strip().splitlines()[-1]                # argparse's usage, then one line
        assert usage.value.code == 2 and "error: " + message in last


def test_its_triplets_keep_the_default_geometry_at_every_size():
    """configs/triplets-default.yaml's disparities are pixels of a 320-wide render: a 192-wide
    sheet asks for 0.6x of them, a 512-wide triplet 1.6x."""
    bench = _nerf_benchmark()
    default = bench.TripletConfig()
    assert default.width == 320
    for (h, w), scale in (((96, 192), 0.6), ((256, 512), 1.6), ((256, 320), 1.0)):
        config = bench.triplet_config(h, w)
        assert (config.height, config.width) == (h, w)
        assert config.disparity_range == pytest.approx(tuple(d * scale for d in default.disparity_range))
        assert config.max_reach == default.max_reach and config.poses == default.poses
    # the real captures' triplets: the real job's settings at the benchmark's sizes
    job = bench.job_triplets()
    config = bench.triplet_config(256, 512, job)
    assert (config.height, config.width, config.max_warp_ratio, config.min_ao_fraction) == (
        256, 512, job.max_warp_ratio, job.min_ao_fraction)
    assert config.disparity_range == pytest.approx(tuple(d * 512 / job.width for d in job.disparity_range))


def test_its_label_count_renders_at_the_real_jobs_settings_and_counts_every_render(fitted_room):
    from factory.nerf import load_nerf
    bench = _nerf_benchmark()
    scene, _report = fitted_room
    counted = bench.job_labels(scene.root, load_nerf(scene.root, "cpu"), 3, seed=0)
    assert (counted["job"], counted["size"], counted["max_warp_ratio"]) == ("configs/job-real.yaml", "224x112", 0.3)
    assert counted["kept"] + sum(counted["rejected"].values()) == 3
    assert set(counted["rejected"]) <= {"non_finite", "low_ao", "flat_image", "photometric"}
    assert bench.parse_args(["--real", "--labels", "30"]).labels == 30
    with pytest.raises(SystemExit):
        bench.parse_args(["--real", "--labels", "-1"])
