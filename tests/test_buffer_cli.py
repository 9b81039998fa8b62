"""`nsf stats` on a store on disk and `nsf buffer check`, through nsf.cli.main."""
from __future__ import annotations

import json

import fsspec

from buffer import BufferConfig, Coordinator, Reader, Writer
from buffer.check import token_record
from buffer.stats import HIST_STRIDE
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
    code = main(["buffer", "check", "memory://nsf-cli-check", "--writers", "1", "--seconds", "1"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["reads"] > 0 and result["torn"] == 0 and result["lost_committed"] == 0
    assert set(result) >= {"reads", "writes", "torn", "mixed_versions", "lost_committed", "expired_leases", "seconds"}
    assert not fsspec.filesystem("memory").exists(result["url"])  # the temporary buffer is removed
