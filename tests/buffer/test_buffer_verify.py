"""Damaged slots of real buffers (made by the Writer, damaged by truncating, overwriting or
deleting their chunk files): quarantined with one warning on open and on read, counted by
`nsf stats`, listed by `nsf buffer verify` and freed by its `--repair`; and the one-pass index
rebuild of large buffers."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import fsspec
import numpy as np
import pytest
from rich.console import Console

from buffer import BufferConfig, Coordinator, Reader, Store, Writer
from buffer.check import token_record
from buffer.index import READY, Index
from buffer.reader import read_valid
from buffer.store import decode_row
from buffer.zarr_adapter import run
from nsf import stats_view
from nsf.cli import main

H, W = 16, 24


def _config(url: str, capacity: int = 12) -> BufferConfig:
    return BufferConfig(url=url, capacity=capacity, height=H, width=W, min_fill=1, seed=0)


def _filled(url: str, count: int = 10, capacity: int = 12) -> dict[int, int]:
    """A buffer at url with `count` committed samples of two scenes; slot -> version."""
    coordinator = Coordinator(_config(url, capacity))
    writer = Writer(coordinator.store, coordinator)
    for i in range(count):
        writer.write(token_record(i + 1, "a" if i % 2 else "b", H, W))
    versions = {slot: version for slot, state, version, _ in coordinator.index_table() if state == READY}
    coordinator.close()
    return versions


def _chunk(url: str, array: str, slot: int) -> Path:
    store = Store.open(url, read_only=True)
    raw = store.meta_chunks.raw if array == "meta" else store.chunks[array].raw
    return Path(url) / array / raw.key(slot)


def _damage(url: str) -> None:
    """Slot 5: meta row truncated to 100 bytes; slot 7: its disparity chunk deleted."""
    os.truncate(_chunk(url, "meta", 5), 100)
    _chunk(url, "disparity", 7).unlink()


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("warning:")]


def test_damaged_rows_are_quarantined_with_one_warning_and_the_rest_used(tmp_path, capfd):
    url = str(tmp_path / "buf")
    versions = _filled(url)
    _damage(url)
    capfd.readouterr()
    coordinator = Coordinator(_config(url))
    err = capfd.readouterr().err
    assert len(err.strip().splitlines()) == 1, err  # one line, no asyncio "Task was destroyed" noise
    (line,) = _warnings(err)
    assert "2 damaged slots quarantined" in line and "slot 5 unreadable meta" in line
    assert "slot 7 missing chunk" in line and "nsf buffer verify" in line
    stats = coordinator.stats()
    assert (stats["ready"], stats["corrupt_rows"], stats["quarantined"]) == (8, 2, [5, 7])
    assert stats["corrupt_reasons"] == {"unreadable meta": 1, "missing chunk": 1}
    reader = Reader(coordinator.store, coordinator, batch_size=4, prefetch=0)
    served = {item["slot"] for _ in range(6) for item in reader.next_batch(timeout=10)["meta"]}
    assert served and not served & {5, 7} and reader.counts["dropped"] == 0
    for slot in set(versions) - {5, 7}:  # every whole sample still reads back valid
        assert read_valid(coordinator.store, slot, versions[slot]) is not None
    writer = Writer(coordinator.store, coordinator)
    assert [writer.write(token_record(50 + i, "a", H, W)) for i in range(2)] == [5, 7]  # reused, lowest first
    assert coordinator.stats()["quarantined"] == []
    coordinator.close()
    assert not _warnings(capfd.readouterr().err)
    reopened = Coordinator(_config(url))  # rewritten: whole again
    assert reopened.stats()["ready"] == 10 and reopened.stats()["corrupt_rows"] == 0
    reopened.close()
    assert not _warnings(capfd.readouterr().err)


def test_damaged_rows_of_a_store_without_files_are_quarantined(tmp_path, capfd):
    url = f"memory://nsf-verify-{tmp_path.name}"  # an fsspec store: zarr's key listing and async reads
    _filled(url)
    store = Store.open(url)
    run(store.meta_chunks.raw.write_async(5, bytes(100)))  # a short row chunk
    run(store.chunks["disparity"].raw.delete_async(7))
    capfd.readouterr()
    try:
        coordinator = Coordinator(_config(url))
        stats = coordinator.stats()
        assert (stats["ready"], stats["quarantined"]) == (8, [5, 7])
        assert len(capfd.readouterr().err.strip().splitlines()) == 1
        coordinator.close()
    finally:
        fsspec.filesystem("memory").rm(url, recursive=True)


def test_stats_on_disk_counts_damaged_rows(tmp_path, capsys):
    url = str(tmp_path / "buf")
    _filled(url)
    _damage(url)
    assert main(["stats", url, "--json"]) == 0
    out = capsys.readouterr()
    stats = json.loads(out.out)
    assert (stats["ready"], stats["corrupt_rows"], stats["quarantined"]) == (8, 2, [5, 7])
    assert len(_warnings(out.err)) == 1
    out = io.StringIO()
    stats_view.print_tables(stats, Console(file=out, width=200))
    assert "| 0 / 2 (missing chunk 1, unreadable meta 1)" in out.getvalue().replace("│", "|")
    assert "| 0 / 2 (slots 5, 7)" in out.getvalue().replace("│", "|")


def test_a_partial_file_a_killed_write_left_is_no_row(tmp_path, capsys):
    """zarr's atomic write of a row goes through `c.3.<uuid>.partial`; one left by a killed
    writer is neither a slot nor damage, with or without the row digest."""
    import time

    from buffer.digest import MARGIN_NS
    from buffer.rebuild import rebuild
    url = str(tmp_path / "buf")
    _filled(url, count=6, capacity=8)
    time.sleep(MARGIN_NS / 1e9 + 0.2)       # rows older than the digest's margin: the digest vouches for them
    Coordinator(_config(url, capacity=8)).close()
    for array in ("meta", "left"):
        row = _chunk(url, array, 3)
        (row.parent / f"{row.name[:-2]}.0123abcd.partial").write_bytes(row.read_bytes())
    capsys.readouterr()
    index, counters = rebuild(Store.open(url, read_only=True))
    assert index.count(READY) == 6 and counters.values["corrupt_rows"] == 0
    assert sorted(index.ready()) == [0, 1, 2, 3, 4, 5]
    assert not _warnings(capsys.readouterr().err)


def test_the_same_damage_is_warned_of_once_per_process(tmp_path, capsys):
    """`nsf stats --watch` rebuilds the index every interval: the warning comes once, not with
    every snapshot line; new damage is warned of again."""
    from buffer.rebuild import rebuild
    url = str(tmp_path / "buf")
    _filled(url)
    _damage(url)
    capsys.readouterr()
    for _ in range(3):
        index, counters = rebuild(Store.open(url, read_only=True))
        assert counters.values["corrupt_rows"] == 2
    assert len(_warnings(capsys.readouterr().err)) == 1
    _chunk(url, "left", 3).unlink()
    rebuild(Store.open(url, read_only=True))
    assert "slot 3 missing chunk" in " ".join(_warnings(capsys.readouterr().err))


def test_reader_quarantines_a_torn_sample_with_one_warning(tmp_path, capfd):
    url = str(tmp_path / "buf")
    _filled(url, count=4, capacity=4)
    left = _chunk(url, "left", 2)
    data = bytearray(left.read_bytes())
    data[10:20] = bytes(255 - b for b in data[10:20])  # same size, other bytes: checksum mismatch
    left.write_bytes(bytes(data))
    capfd.readouterr()
    coordinator = Coordinator(_config(url, capacity=4))
    assert not _warnings(capfd.readouterr().err)  # the open reads no sample chunk
    reader = Reader(coordinator.store, coordinator, batch_size=3, prefetch=0)
    for _ in range(8):
        assert 2 not in {item["slot"] for item in reader.next_batch(timeout=10)["meta"]}
    stats = coordinator.stats()
    assert stats["quarantined"] == [2] and stats["failed_validation"] == 1 and stats["ready"] == 3
    (line,) = _warnings(capfd.readouterr().err)
    assert "slot 2" in line and "quarantined" in line
    coordinator.close()


def test_buffer_verify_counts_every_problem_and_repair_frees_the_damaged(tmp_path, capsys):
    url = str(tmp_path / "buf")
    versions = _filled(url)
    assert main(["buffer", "verify", url]) == 0
    (line,) = capsys.readouterr().out.strip().splitlines()
    assert line == (f"buffer verify: PASS: {url}: 12 slots: ok 10, empty 2, unreadable meta 0, missing chunk 0, "
                    f"torn 0, checksum mismatch 0")
    _damage(url)
    os.truncate(_chunk(url, "ao", 3), 50)  # torn
    right = _chunk(url, "right", 1)
    right.write_bytes(bytes(len(right.read_bytes())))  # checksum mismatch
    assert main(["buffer", "verify", url, "--json"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["passed"] is False and result["repaired"] == 0
    assert result["counts"] == {"ok": 6, "empty": 2, "unreadable meta": 1, "missing chunk": 1, "torn": 1,
                                "checksum mismatch": 1}
    assert result["damaged"] == {"1": "checksum mismatch", "3": "torn", "5": "unreadable meta", "7": "missing chunk"}
    assert main(["buffer", "verify", url]) == 1
    (line,) = capsys.readouterr().out.strip().splitlines()
    assert line.startswith(f"buffer verify: FAIL: {url}: 12 slots: ok 6, empty 2, unreadable meta 1, missing chunk 1, "
                           f"torn 1, checksum mismatch 1; damaged slots 1, 3, 5, 7; ") and "--repair" in line
    kept = {p: p.read_bytes() for p in Path(url).rglob("c.*") if "meta" not in p.parts}

    assert main(["buffer", "verify", url, "--repair"]) == 1
    (line,) = capsys.readouterr().out.strip().splitlines()
    assert "repaired 4" in line
    assert {p: p.read_bytes() for p in Path(url).rglob("c.*") if "meta" not in p.parts} == kept  # no chunk deleted
    assert main(["buffer", "verify", url]) == 0
    assert capsys.readouterr().out.startswith(f"buffer verify: PASS: {url}: 12 slots: ok 6, empty 6,")
    coordinator = Coordinator(_config(url))
    stats = coordinator.stats()
    assert (stats["ready"], stats["corrupt_rows"], stats["quarantined"]) == (6, 0, [])
    for slot in set(versions) - {1, 3, 5, 7}:
        assert read_valid(coordinator.store, slot, versions[slot]) is not None
    assert Writer(coordinator.store, coordinator).write(token_record(99, "a", H, W)) == 1  # free for writers
    coordinator.close()


def test_buffer_verify_of_a_non_buffer_is_one_line(tmp_path, capsys):
    assert main(["buffer", "verify", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a replay buffer" in err[0]


@pytest.mark.parametrize("separator", [".", "/"])
def test_meta_rows_read_file_by_file_match_zarr(tmp_path, separator):
    """The rows read through a listing and plain reads are zarr's own view of the meta array, for
    stores of either chunk key separator (stores made with "/" before "." was the default)."""
    url = str(tmp_path / "buf")
    Store.create(url, 40, H, W)
    if separator == "/":  # the layout of older stores: nested chunk folders
        meta = json.loads((Path(url) / "meta" / "zarr.json").read_text())
        meta["chunk_key_encoding"]["configuration"]["separator"] = "/"
        (Path(url) / "meta" / "zarr.json").write_text(json.dumps(meta))
    store = Store.open(url)
    for slot in (0, 3, 17, 39):
        store.write_meta(slot, {"version": slot + 1, "scene": "s"})
    store.write_meta(17, None)
    assert store.meta_chunks.raw.key(3) == f"c{separator}3{separator}0"
    expected = [decode_row(row, frozen=True) for row in store.meta[:]]
    assert store.read_meta_rows() == expected
    assert [slot for slot, row in enumerate(expected) if row] == [0, 3, 39]


def test_the_rebuilt_index_is_the_one_the_commits_built(tmp_path):
    """An index rebuilt in one pass (`Index.restore_rows`) holds what the coordinator's commits
    built: per-scene counts and histogram sums, and it evicts in the same order."""
    url = str(tmp_path / "buf")
    coordinator = Coordinator(_config(url, capacity=9))
    writer = Writer(coordinator.store, coordinator)
    rng = np.random.default_rng(0)
    for i in range(14):  # a full buffer, 5 evicted
        record = token_record(i + 1, f"s{i % 3}", H, W)
        record["disparity"][:] = rng.uniform(1, 60)
        writer.write(record)
    live = coordinator.index
    coordinator.close()
    rebuilt = Coordinator(_config(url, capacity=9))
    index: Index = rebuilt.index
    assert index.table() == live.table()
    assert index.scene_counts() == live.scene_counts() and index.count(READY) == 9
    for scene in ("s0", "s1", "s2"):
        assert all(np.array_equal(a, b) for a, b in zip(index.ready_hists(scene), live.ready_hists(scene)))
    order = [index.acquire("s0", 0.0, 60.0)[0] for _ in range(9)]
    assert order == [live.acquire("s0", 0.0, 60.0)[0] for _ in range(9)]
    rebuilt.close()


@pytest.mark.slow
def test_open_benchmark_reports_old_and_new_seconds_per_row_count():
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "buffer_open.py"
    done = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["benchmark"] == "buffer_open" and result["capacity"] == 2000
    assert [p["rows"] for p in result["points"]] == [10, 500]
    assert all(p["open_s"] > 0 and p["old_meta_read_s"] > 0 for p in result["points"])
    assert all(p["open_no_digest_s"] > 0 and p["from_digest"] == p["rows"] for p in result["points"])
