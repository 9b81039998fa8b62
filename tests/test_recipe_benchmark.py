"""benchmarks/recipe.py's command line and grid: which runs it makes, the learner config of each,
and its one-line refusals (no training)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "recipe.py"


def _recipe():
    spec = importlib.util.spec_from_file_location("recipe_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module                # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_default_grid_is_a_baseline_per_seed_then_one_change_each_then_the_subsets():
    recipe = _recipe()
    args = recipe.parse_args(["--buffer", "b"])
    assert [r.name for r in args.runs] == ["baseline seed 0", "baseline seed 1", "lr=0.001", "lr=0.004",
                                           "crop=[64,128]", "iters=6", "iters=12", "batch_size=1", "batch_size=4",
                                           "subset=16", "subset=48", "subset=117"]
    assert args.runs[1].overrides == ("seed=1",) and args.runs[4].overrides == ("seed=0", "crop=[64,128]")
    assert [r.subset for r in args.runs[-3:]] == [16, 48, 117] and args.runs[0].subset is None
    args = recipe.parse_args(["--buffer", "b", "--seeds", "3", "--vary", "iters=4", "--subsets", ""])
    assert [(r.name, r.overrides) for r in args.runs] == [("baseline seed 3", ("seed=3",)),
                                                          ("iters=4", ("seed=3", "iters=4"))]
    args = recipe.parse_args(["--seeds", "0,1", "--vary", "", "--subsets", ""])     # the baselines alone
    assert [r.name for r in args.runs] == ["baseline seed 0", "baseline seed 1"]
    assert recipe.parse_args([]).steps is None and recipe.parse_args(["--steps", "200"]).steps == 200
    args = recipe.parse_args(["--quick"])                                   # run_all.py --quick's smoke run
    assert [r.name for r in args.runs] == ["baseline seed 0", "crop=[64,128]", "subset=4"] and args.seconds == 3.0
    assert args.buffer.parts[-4:] == ("nsf-demo", "workspace", "buffers", "demo")


def test_a_run_is_the_demo_learner_with_its_overrides_and_logging_trimmed():
    recipe = _recipe()
    job = SCRIPT.parent.parent / "configs" / "job-demo.yaml"
    base = recipe.learner_config(job, ("seed=0",), None)
    assert (base.model, base.lr, base.pct_start, base.crop, base.batch_size, base.iters) == \
        ("tiny-quarter", 2e-3, 0.1, (96, 192), 2, 8)
    assert base.loss_row == "I"
    assert (base.steps, base.checkpoint_every, base.image_every) == (100000, 100000, 0)   # the budget ends it
    changed = recipe.learner_config(job, ("seed=1", "crop=[64,128]", "batch_size=4"), 150)
    assert (changed.seed, changed.crop, changed.batch_size) == (1, (64, 128), 4)
    assert (changed.steps, changed.checkpoint_every) == (150, 150)
    assert changed.lr == base.lr and changed.iters == base.iters
    configs = [recipe.learner_config(job, run.overrides, None) for run in recipe.parse_args([]).runs]
    assert [c.lr for c in configs[2:4]] == [0.001, 0.004]                  # every default change is a valid config
    assert [(c.iters, c.batch_size) for c in configs[5:9]] == [(6, 2), (12, 2), (8, 1), (8, 4)]


@pytest.mark.parametrize("argv, message", [
    (["--vary", "seed=3"], "--vary 'seed=3': expected KEY=VALUE of a TrainConfig key other than seed"),
    (["--vary", "lr"], "--vary 'lr': expected KEY=VALUE"),
    (["--subsets", "0,16"], "need a seed, subsets >= 1"),
    (["--steps", "0"], "--seconds > 0 and --steps >= 1"),
])
def test_refuses_a_bad_grid_in_one_line(argv, message, capsys):
    recipe = _recipe()
    with pytest.raises(SystemExit) as usage:
        recipe.parse_args(["--buffer", "b"] + argv)
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert usage.value.code == 2 and message in last


def test_table_states_the_baseline_spread():
    recipe = _recipe()
    entry = {"steps": 10, "trained_seconds": 150.0, "load": [3.0, 3.0, 3.0]}
    entries = [dict(entry, run="baseline seed 0", m={"bad2": 60.0, "epe": 4.0}),
               dict(entry, run="baseline seed 1", m={"bad2": 66.5, "epe": 5.0}),
               dict(entry, run="lr=1e-3", m={"bad2": 50.0, "epe": 3.0})]
    text = recipe.table(entries, ["m"])
    assert "| lr=1e-3 | 10 | 150 | 50.0 | 3.00 | 3.00 |" in text
    assert text.endswith("baseline spread over 2 seeds (bad-2 points): m 6.5")
