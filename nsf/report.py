"""The pictures and the Markdown page of `nsf demo` (matplotlib, Agg backend: no display needed).

Every picture function writes one PNG and returns its path. Disparities are in pixels (NaN =
unknown, drawn black); images are uint8 RGB [H,W,3]. Disparity and error panels reuse
`learner.visualize` (the same colours as `nsf predict --vis`): disparities in magma, errors
|pred - GT| in jet from 0 to 4 tau pixels.
"""
from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from buffer import Store  # noqa: E402
from learner.metrics import match_size  # noqa: E402
from learner.visualize import ao_picture, disparity_picture, error_picture  # noqa: E402
from nsf.modelref import SHIPPED_LABEL  # noqa: E402
from nsf.sizes import format_size  # noqa: E402

DPI = 110


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _panel(ax, image: np.ndarray, title: str) -> None:
    ax.imshow(image)
    ax.set_title(title, fontsize=8)
    ax.axis("off")


# -- the buffer ------------------------------------------------------------------------------------

def read_buffer(url: str) -> dict[str, list[dict]]:
    """Every committed sample of the buffer at url, grouped by scene: {scene: [arrays + "meta"]}."""
    store = Store.open(url, read_only=True)
    by_scene: dict[str, list[dict]] = {}
    for slot, meta in enumerate(store.read_meta_rows()):
        if not isinstance(meta, dict):
            continue
        arrays, _ = store.read_slot(slot)
        by_scene.setdefault(meta["scene"], []).append(dict(arrays, meta=meta))
    return by_scene


def buffer_hw(url: str) -> tuple[int, int]:
    """(height, width) of the samples of the buffer at url."""
    store = Store.open(url, read_only=True)
    return store.height, store.width


def triplet_figure(samples: dict[str, list[dict]], path: Path) -> Path:
    """One row per scene: left, center, right views, the NeRF disparity of the center, its AO."""
    scenes = sorted(samples)
    fig, axes = plt.subplots(len(scenes), 5, figsize=(15, 2.3 * len(scenes)), squeeze=False)
    for row, scene in zip(axes, scenes):
        s = samples[scene][0]
        b = s["meta"].get("baseline", float("nan"))
        _panel(row[0], s["left"], f"{scene}: left (-b)")
        _panel(row[1], s["center"], f"center (b = {b:.3f} scene units)")
        _panel(row[2], s["right"], "right (+b)")
        _panel(row[3], disparity_picture(s["disparity"]), "NeRF disparity of center (px)")
        _panel(row[4], ao_picture(s["ao"]), "NeRF AO (0..1, no unit)")
    return _save(fig, path)


def disparity_histogram_figure(samples: dict[str, list[dict]], path: Path) -> Path:
    """Per-scene histograms of every buffer pixel's disparity, and of the pixels with AO >= 0.5."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    values = {s: np.concatenate([x["disparity"].ravel() for x in v]) for s, v in samples.items()}
    confident = {s: np.concatenate([x["disparity"][x["ao"] >= 0.5].ravel() for x in v]) for s, v in samples.items()}
    top = max(float(np.percentile(v, 99.5)) for v in values.values())
    bins = np.linspace(0, top, 60)
    for ax, data, title in ((axes[0], values, "all pixels"), (axes[1], confident, "pixels with AO >= 0.5")):
        for scene in sorted(data):
            ax.hist(data[scene], bins=bins, histtype="step", density=True, lw=1.4,
                    label=f"{scene} ({len(samples[scene])} samples)")
        ax.set_xlabel("disparity (px at the buffer's sample size)")
        ax.set_ylabel("density")
        ax.set_title(f"buffer disparities, {title}", fontsize=9)
    axes[0].legend(fontsize=7)
    return _save(fig, path)


# -- training -----------------------------------------------------------------------------------------

def read_metrics(csv_path: Path) -> dict[str, np.ndarray]:
    """Columns of the learner's metrics.csv as float arrays (empty cells -> NaN)."""
    with csv_path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {key: np.array([float(r[key]) if r.get(key) not in (None, "") else np.nan for r in rows])
            for key in rows[0]}


def loss_figure(csv_path: Path, path: Path) -> Path:
    """The NS loss and its two terms against the step (log scale), plus the label EPE."""
    m = read_metrics(csv_path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for key, label in (("loss", "total NS loss"), ("disparity", "NeRF-disparity term (AO-weighted L1)"),
                       ("photometric", "triplet photometric term")):
        if key in m and np.isfinite(m[key]).any():
            axes[0].plot(m["step"], m[key], label=label, lw=1.2)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("training step")
    axes[0].set_title("loss per logged step", fontsize=9)
    axes[0].legend(fontsize=7)
    if "epe_label" in m:
        axes[1].plot(m["step"], m["epe_label"], color="tab:red", lw=1.2)
    axes[1].set_xlabel("training step")
    axes[1].set_ylabel("px")
    axes[1].set_title("mean |prediction - NeRF disparity| on the training batch", fontsize=9)
    return _save(fig, path)


# -- evaluation ---------------------------------------------------------------------------------------

def prediction_rows(samples: list, predictors: dict, results: dict) -> list[dict]:
    """The rows of `prediction_figure` for `samples`: each method's prediction and that image's
    own metrics (from results = {method: evaluate() result}, matched by image name)."""
    per_image = {m: {r["name"]: r["all"] for r in results[m]["per_image"]} for m in predictors}
    return [{"name": s.name, "left": s.left, "right": s.right, "gt": s.gt,
             "preds": [predictors[m](s.left, s.right, s.ndisp) for m in predictors],
             "metrics": [per_image[m][s.name] for m in predictors]} for s in samples]


def prediction_plot(rows: list[dict], labels: list[str], tau: float = 2.0):
    """Per image two picture rows: left image, GT, each method's disparity titled with its bad-2
    and EPE on that image; then the right image, an empty cell and each method's error map.
    rows: `prediction_rows`. -> the matplotlib figure."""
    n = len(labels) + 2
    fig, axes = plt.subplots(2 * len(rows), n, figsize=(3.0 * n, 2.4 * 2 * len(rows)), squeeze=False)
    for k, row in enumerate(rows):
        top, bottom = axes[2 * k], axes[2 * k + 1]
        gt = row["gt"]
        finite = gt[np.isfinite(gt)]
        vmin, vmax = float(np.percentile(finite, 1)), float(np.percentile(finite, 99))
        _panel(top[0], row["left"], f"{row['name']}: left")
        _panel(top[1], disparity_picture(gt, vmin, vmax), "ground truth (px)")
        _panel(bottom[0], row["right"], "right")
        bottom[1].axis("off")
        for j, (label, pred, m) in enumerate(zip(labels, row["preds"], row["metrics"])):
            _panel(top[2 + j], disparity_picture(match_size(pred, gt.shape), vmin, vmax),
                   f"{label}: bad-2 {m['bad2']:.1f} %, EPE {m['epe']:.2f} px")
            _panel(bottom[2 + j], error_picture(pred, gt, tau), f"{label}: |error| (0..{4 * tau:g} px)")
    return fig


def metrics_figure(table: list[list[str]], header: list[str], path: Path) -> Path:
    """The metrics table as a picture."""
    fig, ax = plt.subplots(figsize=(1.6 * len(header), 0.4 * (len(table) + 1) + 0.3))
    ax.axis("off")
    t = ax.table(cellText=table, colLabels=header, loc="center", cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(9)
    t.auto_set_column_width(list(range(len(header))))       # long dataset names fit their cell
    t.scale(1, 1.4)
    for (r, _), cell in t.get_celld().items():
        if r == 0:
            cell.set_facecolor("#dde4ee")
    return _save(fig, path)


# -- the page -------------------------------------------------------------------------------------------

def reproduce_block(commands: dict[str, dict[str, str]]) -> str:
    """The `nsf eval` command lines ({dataset: {method: line}}) that reproduce the metrics
    table, in its row order, as Markdown."""
    lines = [line for by_method in commands.values() for line in by_method.values()]
    return ("The same rows again with `nsf eval`, one command per row, run in this folder (same input "
            "scale, pairs and iterations; add `--json FILE` to keep a result):\n\n```\n"
            + "\n".join(lines) + "\n```\n")


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def figure_block(picture: Path, out_dir: Path, caption: str) -> str:
    """A Markdown picture (path relative to the report) with its caption below."""
    rel = picture.relative_to(out_dir).as_posix()
    return f"![{caption.split('.')[0]}]({rel})\n\n*{caption}*\n"


# -- the demo's pictures and page ------------------------------------------------------------------------

# (result key, name, unit, format) of the metrics the headline compares; lower is better for each
HEADLINE_METRICS = (("bad2", "bad-2", "%", ".1f"), ("epe", "EPE", "px", ".2f"))


def _change(trained: float, untrained: float, unit: str, spec: str) -> tuple[float, str]:
    """(untrained - trained, e.g. '1.4 points better' / '10.90 px worse'), both from the values
    as printed, so the text agrees with the figures beside it (lower is better)."""
    diff = float(format(untrained, spec)) - float(format(trained, spec))
    if diff == 0:
        return 0.0, "the same at this precision"
    return diff, f"{abs(diff):{spec}} {'points' if unit == '%' else unit} {'better' if diff > 0 else 'worse'}"


def headline(results: dict, dataset: str) -> str:
    """The trained against the untrained network on one dataset ({method: evaluate() result}),
    each metric's direction stated on its own, and which of them improved."""
    t, u, s = (results[m]["all"] for m in ("trained", "untrained", "sgbm"))
    parts, improved = [], []
    for key, name, unit, spec in HEADLINE_METRICS:
        diff, change = _change(t[key], u[key], unit, spec)
        parts.append(f"{name} {t[key]:{spec}} {unit} against {u[key]:{spec}} {unit} untrained ({change})")
        if diff > 0:
            improved.append(name)
    if len(improved) == len(HEADLINE_METRICS):
        verdict = "better than the untrained network in every metric shown"
    elif improved:
        verdict = f"better than the untrained network in {' and '.join(improved)} only"
    else:
        verdict = "NOT better than the untrained network in any metric shown"
    reference = " / ".join(f"{s[key]:{spec}} {unit}" for key, _, unit, spec in HEADLINE_METRICS)
    return (f"**On {dataset} the NS-trained network gets {' and '.join(parts)}: {verdict}** "
            f"(SGBM, for reference: {reference}). bad-2 = share of pixels whose disparity is off by "
            "more than 2 px, EPE = mean absolute disparity error, both at the pair's full resolution; "
            "lower is better for both.")


SMOKE_NOTE = ("**Smoke run (`nsf demo --fast`)**: the smallest sizes and budgets that run every stage. "
              "Its numbers say nothing about the method; run `nsf demo` without `--fast` for a result.")


def metric_rows(metrics: dict) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of the evaluation table: one row per dataset and method."""
    header = ["dataset", "method", "images", "bad-1 %", "bad-2 %", "bad-3 %", "EPE px", "D1 %"]
    rows = []
    for dname, by_method in metrics.items():
        for label, r in by_method.items():
            a = r["all"]
            rows.append([dname, label, str(r["n_images"]), f"{a['bad1']:.1f}", f"{a['bad2']:.1f}",
                         f"{a['bad3']:.1f}", f"{a['epe']:.2f}", f"{a['d1']:.1f}"])
    return header, rows


def _shown(samples: list, count: int) -> list:
    """Up to `count` evenly spaced samples of a dataset (for the prediction pictures)."""
    idx = np.unique(np.linspace(0, len(samples) - 1, min(count, len(samples))).round().astype(int))
    return [samples[i] for i in idx]


def demo_pictures(out: Path, summary: dict, metrics: dict, predictors: dict, datasets: dict) -> dict[str, Path]:
    """Every picture of the demo report under out/pictures -> {key: path}."""
    pics = out / "pictures"
    pics.mkdir(parents=True, exist_ok=True)
    samples = read_buffer(summary["training"]["buffer"])
    made = {"triplets": triplet_figure(samples, pics / "triplets.png"),
            "disparities": disparity_histogram_figure(samples, pics / "buffer-disparity.png")}
    metrics_csv = Path(summary["training"]["run_dir"]) / "metrics.csv"
    if metrics_csv.is_file():
        made["loss"] = loss_figure(metrics_csv, pics / "loss.png")
    labels = list(predictors)
    for dname, dsamples in datasets.items():
        rows = prediction_rows(_shown(dsamples, 3), predictors, metrics[dname])
        made[f"pred:{dname}"] = _save(prediction_plot(rows, labels), pics / f"predictions-{dname}.png")
    header, rows = metric_rows(metrics)
    made["table"] = metrics_figure(rows, header, pics / "metrics.png")
    return made


def _fmt(value, spec: str = ".2f", none: str = "-") -> str:
    return none if value is None else format(value, spec)


def demo_markdown(out: Path, summary: dict, metrics: dict, pictures: dict[str, Path]) -> str:
    """The text of report.md."""
    cfg, job, training, scenes = summary["config"], summary["job"], summary["training"], summary["scenes"]
    head = headline(metrics["motorcycle"], "the real Middlebury Motorcycle pair") if "motorcycle" in metrics else ""
    smoke = cfg.get("smoke", False)
    stage, cpu = summary["stage_seconds"], summary.get("stage_cpu_seconds", {})
    m = summary["machine"]
    lines = [
        "# NS-Factory demo" + (" (smoke run)" if smoke else ""), "",
        *([SMOKE_NOTE, ""] if smoke else []),
        f"{len(scenes)} scene{'s' if len(scenes) > 1 else ''} -> camera poses -> one NeRF each -> stereo "
        "triplets streamed into a replay buffer -> "
        f"a {job['learner']['model']} RAFT-Stereo trained for {job['runtime']['max_seconds'] / 60:g} min with the NeRF-Supervised loss, without any "
        f"ground truth -> evaluated on real photographs.", "",
        head, "",
        f"Total {summary['total_seconds'] / 60:.1f} min on {m['cpu']} ({m['cores']} cores, "
        f"{m['torch_threads']} torch threads{', GPU ' + m['gpu'] if m['gpu'] else ', no GPU'}; load average at "
        f"start {m['load_average_1_5_15'][0]}). Stage wall times (CPU time of the demo process, all "
        "threads, in brackets: on a shared machine the part other processes' load does not move):", "",
        markdown_table(list(stage), [[f"{v / 60:.1f} min ({cpu.get(k, float('nan')) / 60:.1f})"
                                      for k, v in stage.items()]]), "",
        figure_block(pictures["table"], out, "Evaluation on real stereo pairs. "
                     + ("The networks see each pair at the scale `--scale auto` chooses (its largest disparities, "
                        "estimated by a coarse SGBM pass, brought to about the training range; SGBM at full size)"
                        if cfg["eval_scale"] == "auto" else
                        f"All methods see the pairs at {cfg['eval_scale']:g} x their resolution")
                     + " (a tiny CPU network); each prediction is resized "
                     "to the ground truth and its values scaled by gt_W / pred_W. Untrained = same preset, "
                     "same seed, no training."
                     + (f" {SHIPPED_LABEL} = the model shipped in models/ (its card: models/README.md), "
                        "trained longer on the release recipe." if any(SHIPPED_LABEL in m for m in metrics.values())
                        else "")),
        "## 1. Scenes", "",
        markdown_table(["scene", "kind", "registered / images", "reprojection px", "centre error (% of path)",
                        "rotation error deg", "NeRF held-out PSNR dB", "NeRF fit s"],
                       [[s["name"], s["kind"], f"{s['registered']}/{s['total']}", _fmt(s.get("reprojection_error_px")),
                         _fmt(None if s.get("centre_error_of_extent") is None else 100 * s["centre_error_of_extent"], ".3f"),
                         _fmt(s.get("rotation_error_deg"), ".3f"), _fmt(s.get("heldout_psnr")),
                         _fmt(s.get("nerf_seconds"), ".0f")] for s in scenes]), "",
        ("Procedural scenes are posed by COLMAP from their images alone (the `nsf scene add` path); the pose "
         "errors compare those poses with the exact ones after a similarity alignment. "
         if any("centre_error_of_extent" in s for s in scenes) else "")
        + f"NeRFs: `{job['nerf']['preset']}` preset, PSNR on held-out views (every 8th image).", "",
        "## 2. The replay buffer", "",
        figure_block(pictures["triplets"], out, "One buffer sample per scene: the three rectified views the "
                     "NeRF rendered (left and right cameras moved by -b and +b along the center camera's x "
                     "axis), the center's NeRF disparity (px) and its ambient occlusion (AO, the label's "
                     "confidence: bright = reliable)."),
        figure_block(pictures["disparities"], out, "Distribution of the NeRF disparities in the buffer per "
                     f"scene. Baselines are chosen per triplet so that its median disparity is uniform in "
                     f"{job['workers']['triplets']['disparity_range']} px at the {format_size(buffer_hw(training['buffer']))} sample size."),
        "## 3. Training", "",
        f"{training['steps']} steps of the `{job['learner']['model']}` preset (target {training['target_steps']}; "
        f"{'stopped by the time budget' if training['stopped'] else 'all steps done'}) in "
        f"{training['seconds'] / 60:.1f} min, {training['ready']} samples in the buffer at the end. "
        f"Job file: `{Path(training['job_file']).name}`; run folder `{Path(training['run_dir']).relative_to(out)}`.", "",
    ]
    if "loss" in pictures:
        lines.append(figure_block(pictures["loss"], out, "Training curves from the run's metrics.csv: the NS "
                                  "loss and its terms (left, log scale) and the mean distance between the "
                                  "prediction and the NeRF disparity on the training batch (right)."))
    lines += ["## 4. Predictions on real pairs", ""]
    for key, path in pictures.items():
        if key.startswith("pred:"):
            lines.append(figure_block(path, out, f"{key[5:]}: left image, ground truth (black = unknown) and "
                                      "each method's disparity on one colour scale (top rows); right image and "
                                      "each method's |error| against the ground truth, 0 to 8 px (bottom rows)."))
    header, rows = metric_rows(metrics)
    lines += ["## 5. Metrics", "", markdown_table(header, rows), "",
              reproduce_block(summary["eval_commands"]),
              "Files: `metrics.json` (the evaluation results), `model.pt` (the trained network), "
              "`untrained.pt` (the untrained one), `demo.json` (everything above), "
              "`workspace/` (scenes, buffer, run).", ""]
    return "\n".join(lines)
