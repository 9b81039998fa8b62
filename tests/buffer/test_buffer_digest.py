"""The row digest (`buffer.digest`) on real buffers written through a Coordinator and a Writer:
an index rebuilt with it equals one rebuilt from the rows alone; rows rewritten, cleared or
damaged after it are read (and judged) instead of taken from it; a damaged digest is ignored."""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import zarr

from buffer import BufferConfig, Coordinator, Store, Writer
from buffer.check import token_record
from buffer.digest import ATTR, GROUP, MARGIN_NS, held_rows, refresh
from buffer.index import READY, Index
from buffer.rebuild import rebuild
from buffer.verify import MISSING_CHUNK, UNREADABLE_META, verify

H, W = 16, 24
CAPACITY = 12


def _config(url: str) -> BufferConfig:
    return BufferConfig(url=url, capacity=CAPACITY, height=H, width=W, min_fill=1, seed=0)


def _settle(url: str) -> None:
    """Wait until every meta row file was last changed more than the digest's margin ago, so a
    digest written now may vouch for all of them (follows the files, generous timeout)."""
    folder = Path(url) / "meta"
    deadline = time.monotonic() + 60
    while True:
        newest = max((max(e.stat().st_mtime_ns, e.stat().st_ctime_ns) for e in os.scandir(folder)), default=0)
        if newest < time.time_ns() - MARGIN_NS - 50_000_000:
            return
        assert time.monotonic() < deadline, "meta row files keep changing"
        time.sleep(0.1)


def _write(url: str, count: int, first: int = 1, close: bool = True) -> Coordinator:
    """A coordinator session committing `count` samples of three scenes (tokens first...), then
    (close) waiting for the rows to settle and closing, which writes the digest."""
    coordinator = Coordinator(_config(url))
    writer = Writer(coordinator.store, coordinator)
    rng = np.random.default_rng(first)
    for i in range(first, first + count):
        record = token_record(i, f"s{i % 3}", H, W)
        record["disparity"][:] = rng.uniform(1, 60, (H, W))
        writer.write(record)
    if close:
        _settle(url)
        coordinator.close()
    return coordinator


def _open(url: str) -> tuple[Index, dict, int]:
    """(rebuilt index, its counters' values, rows taken from the digest) of the store at url."""
    index, counters = rebuild(Store.open(url, read_only=True))
    return index, dict(counters.values), held_rows(Store.open(url, read_only=True)).from_digest


def _without_digest(url: str, tmp_path: Path) -> Index:
    """The index rebuilt from the rows alone: of a copy of the store without its digest."""
    copy = tmp_path / "copy"
    shutil.copytree(url, copy, ignore=shutil.ignore_patterns(GROUP))
    index, _, taken = _open(str(copy))
    assert taken == 0
    shutil.rmtree(copy)
    return index


def _assert_same(a: Index, b: Index) -> None:
    assert a.table() == b.table()
    assert a.scene_counts() == b.scene_counts() and a.next_version == b.next_version
    assert a.quarantined == b.quarantined
    assert [s.order for s in a.slots] == [s.order for s in b.slots]
    for scene in a.scene_counts():
        assert all(np.array_equal(x, y) for x, y in zip(a.ready_hists(scene), b.ready_hists(scene)))
    evictions = [[index.acquire("s0", 0.0, 60.0)[0] for _ in range(CAPACITY)] for index in (a, b)]
    assert evictions[0] == evictions[1]


def test_index_rebuilt_with_the_digest_equals_the_one_without(tmp_path):
    url = str(tmp_path / "buf")
    _write(url, 17)  # full, 5 evicted
    index, _, taken = _open(url)
    assert taken == CAPACITY and index.count(READY) == CAPACITY
    assert sum(index.ready_hists("s1")[0]) > 0
    _assert_same(index, _without_digest(url, tmp_path))


def test_rows_changed_since_the_digest_are_read_not_taken(tmp_path):
    url = str(tmp_path / "buf")
    _write(url, 8)
    store = Store.open(url)
    record = store.read_meta(2)
    store.write_meta(2, dict(record, scene="moved"))  # same length row, rewritten at once
    store.write_meta(3, None)  # cleared
    index, _, taken = _open(url)
    assert taken == 8 - 2
    assert index.slots[2].scene == "moved" and index.slots[3].state != READY
    _assert_same(index, _without_digest(url, tmp_path))
    second = _write(url, 9, first=100, close=False)  # a second session: commits and evictions, no digest yet
    index, _, taken = _open(url)
    assert index.table() == second.index_table()
    assert taken < 8
    second.close()
    _assert_same(_open(url)[0], _without_digest(url, tmp_path))


def test_rows_newer_than_the_margin_are_not_vouched_for(tmp_path):
    """A digest written right after a commit does not vouch for rows changed within `MARGIN_NS`
    of its scan (a rewrite within the file system's timestamp granularity would look unchanged)."""
    url = str(tmp_path / "buf")
    _write(url, 4)
    coordinator = _write(url, 2, first=50, close=False)
    coordinator.close()  # the digest at once
    scanned = Store.open(url, read_only=True).group[GROUP].attrs[ATTR]["scanned_ns"]
    folder = Path(url) / "meta"
    old = {e.name for e in os.scandir(folder) if e.name.startswith("c.")
           and max(e.stat().st_mtime_ns, e.stat().st_ctime_ns) < scanned - MARGIN_NS}
    index, _, taken = _open(url)
    assert taken == len(old) and len(old) >= 4  # the settled rows (the new ones too on a stalled machine)
    _assert_same(index, _without_digest(url, tmp_path))


def test_damage_after_the_digest_is_still_quarantined(tmp_path):
    url = str(tmp_path / "buf")
    _write(url, 10)
    store = Store.open(url)
    os.truncate(Path(url) / "meta" / store.meta_chunks.raw.key(5), 100)  # in place: same file
    row = Path(url) / "meta" / store.meta_chunks.raw.key(6)
    garbage = bytes(255 for _ in range(row.stat().st_size))
    with open(row, "r+b") as f:  # same size, same inode
        f.write(garbage)
    (Path(url) / "disparity" / store.chunks["disparity"].raw.key(7)).unlink()  # the row is unchanged
    index, values, taken = _open(url)
    assert taken == 10 - 2
    assert sorted(index.quarantined) == [5, 6, 7] and values["corrupt_rows"] == 3
    assert index.count(READY) == 7
    _, counters = rebuild(Store.open(url, read_only=True))
    assert counters.damage == {UNREADABLE_META: 2, MISSING_CHUNK: 1}
    _assert_same(index, _without_digest(url, tmp_path))
    result = verify(Store.open(url), repair=True)  # clears the damaged rows; the digest stays safe
    assert result["repaired"] == 3
    index, values, taken = _open(url)
    assert not index.quarantined and values["corrupt_rows"] == 0 and index.count(READY) == 7
    assert all(index.slots[slot].state != READY for slot in (5, 6, 7))
    _assert_same(index, _without_digest(url, tmp_path))


def test_a_damaged_or_foreign_digest_is_ignored(tmp_path):
    url = str(tmp_path / "buf")
    _write(url, 9)
    expected = _without_digest(url, tmp_path)
    chunk = next((Path(url) / GROUP / "version" / "c").iterdir())
    chunk.write_bytes(b"\x00" * 7)  # unreadable
    index, _, taken = _open(url)
    assert taken == 0
    _assert_same(index, expected)
    assert refresh(Store.open(url))  # a fresh one replaces it
    assert _open(url)[2] > 0
    group = zarr.open_group(str(Path(url) / GROUP), mode="r+")
    group.attrs[ATTR] = dict(group.attrs[ATTR], schema=99)  # another schema version
    index, _, taken = _open(url)
    assert taken == 0
    _assert_same(index, _without_digest(url, tmp_path))


def test_a_memory_store_reads_every_row_and_writes_no_digest():
    store = Store.create("memory://digest-test", CAPACITY, H, W)
    coordinator = Coordinator(_config("memory://digest-test"), store=store)
    writer = Writer(store, coordinator)
    for i in range(5):
        writer.write(token_record(i + 1, "a", H, W))
    coordinator.close()
    assert not refresh(store) and GROUP not in store.group
    held = held_rows(store)
    assert held.from_digest == 0 and held.stats is None and len(held.rows) == 5
    assert rebuild(store)[0].count(READY) == 5
