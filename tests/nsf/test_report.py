"""The demo report (nsf/report.py) built from a real buffer and real evaluations: sizes, the
smoke-run label, the headline's per-metric verdict, per-image picture titles, the AO colour bar."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from buffer import BufferConfig, Coordinator, Writer
from buffer.check import token_record
from learner.datasets import open_dataset
from learner.evaluate import evaluate, sgbm_predictor
from learner.visualize import BAR_WIDTH, add_colour_bar, ao_picture, colorize
from nsf.cli import main
from nsf.config import to_dict
from nsf.demo import demo_config, demo_job, machine, write_job
from nsf.report import demo_markdown, demo_pictures, prediction_plot, prediction_rows
from tests.conftest import require_data

H, W = 16, 24          # buffer samples: 24 wide, 16 high
LEGACY = ("stereo", "middlebury-2001-2006", "manifest.json")


def _write_buffer(url: str) -> None:
    coordinator = Coordinator(BufferConfig(url=url, capacity=4, height=H, width=W, min_fill=1))
    writer = Writer(coordinator.store, coordinator)
    for i in range(4):
        writer.write(token_record(i + 1, f"scene{i % 2}", H, W))
    coordinator.close()


def _gt_predictor(samples, change):
    """A predictor that returns change(ground truth) for the samples it knows (by left image)."""
    truth = {id(s.left): np.nan_to_num(s.gt, nan=0.0, posinf=0.0) for s in samples}

    def predict(left, right, ndisp=None):
        return change(truth[id(left)].copy()).astype(np.float32)
    return predict


def _half_columns_off(gt):
    gt[:, ::2] += 40.0            # half the pixels 40 px off: bad-2 ~50 %, EPE ~20 px
    return gt


@pytest.fixture(scope="module")
def evaluated():
    """Real evaluations on Motorcycle and two Middlebury pairs: 'trained' is right on half the
    pixels and 40 px off on the rest, 'untrained' 3 px off everywhere (better EPE, worse bad-2)."""
    datasets = {"motorcycle": open_dataset("motorcycle"),
                "middlebury-2001-2006": open_dataset(f"middlebury-legacy:{require_data(*LEGACY)}")[:2]}
    everything = [s for samples in datasets.values() for s in samples]
    predictors = {"trained": _gt_predictor(everything, _half_columns_off),
                  "untrained": _gt_predictor(everything, lambda gt: gt + 3.0),
                  "sgbm": sgbm_predictor()}
    metrics = {d: {m: evaluate(p, samples, name=d, method=m) for m, p in predictors.items()}
               for d, samples in datasets.items()}
    return metrics, predictors, datasets


@pytest.fixture(scope="module")
def built(tmp_path_factory, evaluated):
    """The demo's pictures for a real buffer and the evaluations -> (out, summary, metrics, pictures)."""
    metrics, predictors, datasets = evaluated
    out = tmp_path_factory.mktemp("report") / "demo"
    url = str(out / "workspace" / "buffers" / "demo")
    _write_buffer(url)
    run_dir = out / "workspace" / "runs" / "demo"
    run_dir.mkdir(parents=True)
    _, job = write_job(demo_job(), out, out / "workspace")
    summary = {"config": to_dict(demo_config()), "job": to_dict(job), "machine": machine(),
               "scenes": [{"name": "scene0", "kind": "procedural (room)", "registered": 8, "total": 8}],
               "training": {"buffer": url, "run_dir": str(run_dir), "steps": 3, "target_steps": 3, "stopped": False,
                            "seconds": 1.0, "ready": 4, "job_file": str(out / "job-demo.yaml")},
               "eval_commands": {}, "stage_seconds": {"scenes": 1.0}, "total_seconds": 1.0}
    return out, summary, metrics, demo_pictures(out, summary, metrics, predictors, datasets)


def _report(built, fast: bool) -> str:
    out, summary, metrics, pictures = built
    summary = dict(summary, config=to_dict(demo_config(fast=fast)))
    return demo_markdown(out, summary, metrics, pictures)


def test_stats_and_report_print_the_same_buffer_as_width_x_height(built, capsys):
    assert f"at the {W}x{H} sample size" in _report(built, fast=False)
    assert main(["stats", built[1]["training"]["buffer"]]) == 0
    assert f"slots of {W}x{H}" in capsys.readouterr().out


def test_size_options_read_width_x_height():
    from nsf.cli import build_parser
    parser = build_parser()
    assert parser.parse_args(["synth", "s", "--size", "320x240"]).size_hw == (240, 320)
    assert parser.parse_args(["export", "--model", "m.pt", "--format", "onnx", "--out", "m.onnx",
                              "--size", "640x480"]).size_hw == (480, 640)
    assert parser.parse_args(["export", "--model", "m.pt", "--format", "onnx", "--out", "m.onnx"]).size_hw == (480, 640)


def test_a_fast_run_is_labelled_a_smoke_run(built):
    fast = _report(built, fast=True)
    assert fast.startswith("# NS-Factory demo (smoke run)") and "say nothing about the method" in fast
    full = _report(built, fast=False)
    assert "smoke" not in full.lower()


def test_headline_states_each_metric_direction(built, evaluated):
    metrics = evaluated[0]["motorcycle"]
    t, u = metrics["trained"]["all"], metrics["untrained"]["all"]
    assert t["bad2"] < u["bad2"] and t["epe"] > u["epe"]          # the mixed case the evaluation built
    report = _report(built, fast=False)
    head = next(line for line in report.splitlines() if line.startswith("**On the real Middlebury Motorcycle"))
    r = {k: (round(t[k], n), round(u[k], n)) for k, n in (("bad2", 1), ("epe", 2))}   # as printed
    bad2 = f"bad-2 {t['bad2']:.1f} % against {u['bad2']:.1f} % untrained ({r['bad2'][1] - r['bad2'][0]:.1f} points better)"
    epe = f"EPE {t['epe']:.2f} px against {u['epe']:.2f} px untrained ({r['epe'][0] - r['epe'][1]:.2f} px worse)"
    assert bad2 in head and epe in head
    assert "in bad-2 only" in head and "every metric" not in head


def test_prediction_titles_show_each_images_own_metrics(evaluated):
    metrics, predictors, datasets = evaluated
    results = metrics["middlebury-2001-2006"]
    fig = prediction_plot(prediction_rows(datasets["middlebury-2001-2006"], predictors, results), list(predictors))
    titles = [ax.get_title() for ax in fig.axes]
    for image in results["sgbm"]["per_image"]:
        m = image["all"]
        assert f"sgbm: bad-2 {m['bad2']:.1f} %, EPE {m['epe']:.2f} px" in titles
    aloe, art = (r["all"]["bad2"] for r in results["sgbm"]["per_image"])
    assert f"{aloe:.1f}" != f"{art:.1f}"                  # the two panels show different figures
    mean = results["sgbm"]["all"]
    assert not any(f"bad-2 {mean['bad2']:.1f} %, EPE {mean['epe']:.2f} px" in t for t in titles)


def _ink_right_edge(picture: np.ndarray, image_width: int) -> int:
    """Rightmost dark column of the tick labels' top rows (the top tick's text)."""
    labels = picture[:12, image_width + 4 + BAR_WIDTH:].min(axis=2)          # [12, LABEL_WIDTH]
    return int(np.nonzero((labels < 128).any(axis=0))[0].max())


def test_ao_colour_bar_has_no_pixel_unit():
    ao = np.linspace(0, 1, 64 * 80, dtype=np.float32).reshape(64, 80).astype(np.float16)
    text_width = {t: cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)[0][0] for t in ("1.0", "1.0px")}
    edge = _ink_right_edge(ao_picture(ao), 80)
    assert edge <= 3 + text_width["1.0"] + 1                               # "1.0", no "px"
    px_bar = add_colour_bar(colorize(ao.astype(np.float32), 0.0, 1.0), 0.0, 1.0)
    assert _ink_right_edge(px_bar, 80) > 3 + text_width["1.0"] + 1         # a disparity bar says px

