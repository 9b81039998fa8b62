"""`nsf stats` on a store on disk and `nsf buffer check`, through nsf.cli.main."""
from __future__ import annotations

import json
import re

import fsspec
import numpy as np

from buffer import BufferConfig, Coordinator, Reader, Store, Writer, offline_stats
from buffer.check import token_record
from buffer.stats import HIST_STRIDE
from nsf import stats_view
from nsf.cli import main

H, W = 16, 24


def test_stats_from_disk(tmp_path, capsys):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(BufferConfig(url=url, capacity=8, height=H, width=W, min_fill=1))
    writer = Writer(coordinator.store, coordinator)
    for i in range(10):
        record = token_record(i + 1, "near" if i % 2 else "far", H, W)
        record["disparity"][:] = 40.0 if i % 2 else 4.0
        writer.write(record)
    reader = Reader(coordinator.store, coordinator, batch_size=2, prefetch=0)
    reader.next_batch(timeout=5)
    coordinator.close()

    assert main(["stats", url, "--json", "--plot", str(tmp_path / "fig.png")]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert (stats["capacity"], stats["ready"], stats["inserts"], stats["samples"]) == (8, 8, 10, 2)
    assert stats["samples_per_insert"] == 0.2
    assert {k: v["count"] for k, v in stats["scenes"].items()} == {"far": 4, "near": 4}
    assert stats["scenes"]["near"]["mean_disparity"] == 42.0 and stats["scenes"]["far"]["mean_disparity"] == 6.0
    grid = -(-H // HIST_STRIDE) * -(-W // HIST_STRIDE)  # pixels on the histogram grid
    assert sum(stats["scenes"]["far"]["disparity_hist"]) == 4 * grid
    assert (tmp_path / "fig.png").stat().st_size > 10_000

    assert main(["stats", url]) == 0
    table = capsys.readouterr().out
    assert "near" in table and "samples per insert" in table


def test_stats_of_a_non_buffer_fails(tmp_path, capsys):
    assert main(["stats", str(tmp_path)]) == 2
    assert "not a replay buffer" in capsys.readouterr().err


def test_buffer_check_command(capsys):
    code = main(["buffer", "check", "memory://nsf-cli-check", "--writers", "1", "--seconds", "1", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["reads"] > 0 and result["torn"] == 0 and result["lost_committed"] == 0
    assert result["passed"] is True
    assert set(result) >= {"reads", "writes", "torn", "mixed_versions", "lost_committed", "expired_leases", "seconds"}
    assert not fsspec.filesystem("memory").exists(result["url"])  # the temporary buffer is removed


def test_buffer_check_prints_a_verdict_with_its_counts(tmp_path, capsys):
    assert main(["buffer", "check", str(tmp_path), "--writers", "1", "--seconds", "1"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("buffer check: PASS: ")
    counts = re.search(r"PASS: (\d+) samples read, (\d+) written; torn (\d+), mixed versions (\d+), "
                       r"lost committed (\d+)", lines[0])
    reads, writes, torn, mixed, lost = (int(v) for v in counts.groups())
    assert reads > 0 and writes > 0 and (torn, mixed, lost) == (0, 0, 0)
    assert not any(tmp_path.iterdir())                          # its temporary buffer is gone


def test_buffer_check_of_a_missing_folder_is_an_error(tmp_path, capsys):
    missing = tmp_path / "not" / "there"
    assert main(["buffer", "check", str(missing), "--writers", "1", "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0] and "no such folder" in err[0]
    assert not (tmp_path / "not").exists()                      # nothing created behind the user's back


def test_stats_plot_axes_follow_the_data_and_label_every_line(tmp_path, clock):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(BufferConfig(url=url, capacity=8, height=H, width=W, min_fill=1, snapshot_seconds=0.05),
                              clock=clock)
    writer = Writer(coordinator.store, coordinator)
    rng = np.random.default_rng(0)
    for i in range(6):
        record = token_record(i + 1, "near" if i % 2 else "far", H, W)
        record["disparity"][:] = rng.uniform(2.0, 28.0 if i % 2 else 10.0, (H, W))
        writer.write(record)
        clock.advance(0.1)
        coordinator.snapshot()                                  # a few fill / rate snapshots
    coordinator.close()
    fig = stats_view.figure(offline_stats(Store.open(url, read_only=True)))
    try:
        disparity, history = fig.axes[:2]
        low, high = disparity.get_xlim()
        assert 0.0 <= low <= 2.0 and 28.0 <= high <= 32.0        # the bins holding data (4 px wide), not 0-256
        assert [t.get_text() for t in disparity.get_legend().get_texts()] == ["far (3 samples)", "near (3 samples)"]
        assert [t.get_text() for t in history.get_legend().get_texts()] == ["fill (ready / capacity)",
                                                                           "inserts/s", "samples/s"]
        drawn = [line for ax in fig.axes[1:] for line in ax.get_lines()]
        assert len(drawn) == 3                                   # every line drawn is in the legend
    finally:
        import matplotlib.pyplot as plt
        plt.close(fig)
