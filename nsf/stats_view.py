"""Views of a buffer `stats()` dict (buffer/stats.py): a rich table and a matplotlib figure.

Functions take the plain dict only, so the same views serve a store read from disk and a
live job (`nsf stats --watch`, later).
"""
from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.table import Table

from nsf.sizes import format_size


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB"


def _rejected(count: int, reasons: dict | None) -> str:
    """'3 (flat_image 2, nan_disparity 1)': refused records (or damaged rows) and their reasons."""
    detail = ", ".join(f"{reason} {n}" for reason, n in sorted((reasons or {}).items()))
    return f"{count} ({detail})" if detail else str(count)


def _quarantined(slots: list | None) -> str:
    """'2 (slots 3, 7)': slots holding a damaged sample, never sampled until rewritten."""
    return f"{len(slots)} (slots {', '.join(map(str, slots))})" if slots else "0"


def overview_table(stats: dict) -> Table:
    """Buffer-wide figures: fill, counts, rates, blocking, failures."""
    table = Table(title=f"buffer {stats.get('url', '')}", show_header=False)
    table.add_column("figure", style="bold")
    table.add_column("value")
    rows = [
        ("size", f"{stats['capacity']} slots of {format_size((stats.get('height'), stats.get('width')))} "
                 f"({stats.get('compression')})"),
        ("ready / writing / free", f"{stats['ready']} / {stats.get('writing', 0)} / {stats.get('free', 0)}"
                                   f"  (fill {stats.get('fill', 0):.0%})"),
        ("inserts / samples", f"{stats['inserts']} / {stats['samples']}"),
        ("samples per insert", f"{stats['samples_per_insert']:.2f} (target {stats.get('target_samples_per_insert', 0):g})"),
        ("insert / sample rate", f"{stats.get('insert_rate', 0):.1f} / {stats.get('sample_rate', 0):.1f} per s"),
        ("sample age mean / max", f"{stats['sample_age']['mean']:.1f} / {stats['sample_age']['max']:.1f} s"),
        ("uses before eviction", f"{stats['uses_before_eviction']['mean']:.2f} over "
                                 f"{stats['uses_before_eviction']['evicted']} evicted"),
        ("blocked insert / sample", f"{stats['blocked_seconds']['insert']:.1f} / {stats['blocked_seconds']['sample']:.1f} s"),
        ("leases / expired / aborted", f"{stats['leases']} / {stats['expired_leases']} / {stats['aborted']}"),
        ("rejected records", _rejected(stats["rejected"], stats.get("rejected_reasons"))),
        ("failed validation / quarantined", f"{stats['failed_validation']} / {_quarantined(stats.get('quarantined'))}"),
        ("overwritten reads / corrupt rows", f"{stats['overwritten_reads']} / "
                                             f"{_rejected(stats['corrupt_rows'], stats.get('corrupt_reasons'))}"),
        ("bytes written", _mb(stats["bytes_written"])),
    ]
    for name, value in rows:
        table.add_row(name, value)
    return table


def scenes_table(stats: dict) -> Table:
    """One row per scene: count, share, inserts, samples, rejected, mean disparity."""
    table = Table(title="scenes")
    for column in ("scene", "count", "share", "inserts", "samples", "rejected", "mean disparity (px)"):
        table.add_column(column, justify="left" if column == "scene" else "right")
    for name, s in sorted(stats["scenes"].items()):
        table.add_row(name, str(s["count"]), f"{s['share']:.1%}", str(s["inserts"]), str(s["samples"]),
                      str(s["rejected"]), f"{s['mean_disparity']:.1f}")
    return table


def rejections_table(stats: dict) -> Table | None:
    """One row per scene and reason of the records writers refused; None when there are none."""
    rows = [(name, reason, n) for name, s in sorted(stats["scenes"].items())
            for reason, n in sorted((s.get("rejected_reasons") or {}).items())]
    if not rows:
        return None
    table = Table(title="rejected records")
    for column in ("scene", "reason", "records"):
        table.add_column(column, justify="right" if column == "records" else "left")
    for name, reason, n in rows:
        table.add_row(name, reason, str(n))
    return table


def print_tables(stats: dict, console: Console | None = None) -> None:
    console = console or Console()
    console.print(overview_table(stats))
    console.print(scenes_table(stats))
    rejections = rejections_table(stats)
    if rejections is not None:
        console.print(rejections)


def figure(stats: dict):
    """Per-scene disparity distributions (the paper's Fig. 5) and the fill / rate history, as a
    matplotlib figure: the disparity axis spans the histogram bins that hold data, every line
    is in a legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_disp, ax_hist) = plt.subplots(1, 2, figsize=(12, 4.5))
    edges = np.asarray(stats["histogram_edges"]["disparity"])
    used = np.zeros(len(edges) - 1, bool)                    # bins holding any scene's pixels
    for name, s in sorted(stats["scenes"].items()):
        counts = np.asarray(s["disparity_hist"], np.float64)
        if counts.sum():
            ax_disp.stairs(counts / counts.sum(), edges, label=f"{name} ({s['count']} samples)")
            used |= counts > 0
    if used.any():
        first, last = np.flatnonzero(used)[[0, -1]]
        ax_disp.set_xlim(edges[first], edges[last + 1])
        ax_disp.legend(fontsize="small")
    ax_disp.set_xlabel(f"disparity (px; bins of {edges[1] - edges[0]:g} px)")
    ax_disp.set_ylabel("fraction of pixels")
    ax_disp.set_title("disparity distribution per scene")

    history = np.asarray(stats.get("history") or [], np.float64).reshape(-1, 4)  # [T, (t, ready, inserts, samples)]
    if len(history):
        t = history[:, 0] - history[0, 0]
        ax_hist.plot(t, history[:, 1] / stats["capacity"], color="black", label="fill (ready / capacity)")
        ax_hist.set_ylim(0, 1.05)
        ax_hist.set_ylabel("fill")
        handles, labels = ax_hist.get_legend_handles_labels()
        if len(history) > 1:
            rates = ax_hist.twinx()
            dt = np.maximum(np.diff(t), 1e-9)
            rates.step(t[1:], np.diff(history[:, 2]) / dt, where="pre", label="inserts/s")
            rates.step(t[1:], np.diff(history[:, 3]) / dt, where="pre", label="samples/s")
            rates.set_ylabel("per second")
            more, more_labels = rates.get_legend_handles_labels()
            handles, labels = handles + more, labels + more_labels
        ax_hist.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
                       fontsize="small")                   # below the axes: no line hidden
    ax_hist.set_xlabel("time (s)")
    ax_hist.set_title("fill and rates")
    fig.tight_layout()
    return fig


def plot(stats: dict, path: Path) -> Path:
    """`figure(stats)` written as a PNG to path."""
    fig = figure(stats)
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
