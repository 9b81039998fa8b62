"""Store and writer/reader on memory:// and a local path: schema, bad input, full disk."""
from __future__ import annotations

import errno

import numpy as np
import pytest
import zarr
from zarr.storage import FsspecStore, LocalStore, WrapperStore

from buffer import BufferConfig, BufferError, Coordinator, Reader, Store, Writer
from buffer.check import classify, token_record
from buffer.reader import read_valid
from buffer.store import encode_row

H, W = 16, 24


def _config(url, **kw):
    return BufferConfig(**{"url": url, "capacity": 6, "height": H, "width": W, "min_fill": 1, **kw})


def _fill(coordinator, n, scene="a", first_token=1):
    writer = Writer(coordinator.store, coordinator)
    return [writer.write(token_record(first_token + i, scene, H, W)) for i in range(n)]


def test_roundtrip_and_validated_batch(url):
    coordinator = Coordinator(_config(url))
    slots = _fill(coordinator, 4)
    assert slots == [0, 1, 2, 3]
    reader = Reader(coordinator.store, coordinator, batch_size=3, prefetch=0)
    batch = reader.next_batch(timeout=5)
    assert batch["left"].shape == (3, H, W, 3) and batch["ao"].dtype.is_floating_point
    for i, meta in enumerate(batch["meta"]):
        arrays = {k: batch[k][i].numpy() for k in ("left", "center", "right", "disparity")}
        arrays["ao"] = batch["ao"][i].numpy().astype(np.float16)
        assert classify(arrays, meta) == "ok"
    coordinator.close()
    reopened = Store.open(url)
    arrays, meta = reopened.read_slot(2)
    assert meta["token"] == 3 and meta["scene"] == "a"
    np.testing.assert_array_equal(arrays["disparity"], token_record(3, "a", H, W)["disparity"])


def test_schema_mismatch_names_both(url):
    Store.create(url, 6, H, W)
    with pytest.raises(BufferError) as err:
        Coordinator(_config(url, height=32))
    assert "height 16, width 24" in str(err.value) and "height 32, width 24" in str(err.value)
    with pytest.raises(BufferError, match="already exists"):
        Store.create(url, 6, H, W)


def test_not_a_buffer(url, tmp_path):
    with pytest.raises(BufferError, match="not a replay buffer"):
        Store.open(url)
    zarr.open_group(url, mode="w", zarr_format=3)  # a Zarr group, but not ours
    with pytest.raises(BufferError, match="not a replay buffer"):
        Store.open(url)


def test_wrong_record_is_rejected(url):
    coordinator = Coordinator(_config(url))
    record = token_record(1, "a", H, W)
    record["disparity"] = record["disparity"].astype(np.float64)
    with pytest.raises(BufferError, match="disparity"):
        Writer(coordinator.store, coordinator).write(record)
    assert coordinator.stats()["leases"] == 0
    coordinator.close()


def test_corrupt_meta_row(url):
    coordinator = Coordinator(_config(url))
    _fill(coordinator, 3)
    coordinator.close()
    store = Store.open(url)
    row = encode_row({"version": 1}, store.meta_bytes)
    row[4:12] = 0xC1  # 0xc1 is never valid msgpack
    store.meta[1] = row
    with pytest.raises(BufferError, match="slot 1 is corrupt"):
        store.read_meta(1)
    rebuilt = Coordinator(_config(url), store)
    stats = rebuilt.stats()
    assert stats["corrupt_rows"] == 1 and stats["ready"] == 2
    assert [s[1] for s in rebuilt.index_table()[:3]] == ["ready", "free", "ready"]
    for slot in (0, 2):
        assert read_valid(store, slot, rebuilt.index.slots[slot].version) is not None
    rebuilt.close()


class _FullDisk(WrapperStore):
    """A store whose writes fail with ENOSPC once `full` is set (a disk filling up)."""

    full = False

    async def set(self, key, value):
        if type(self).full:
            raise OSError(errno.ENOSPC, "No space left on device", key)
        await self._store.set(key, value)


def test_full_disk_keeps_committed(url):
    coordinator = Coordinator(_config(url))
    _fill(coordinator, 6)
    versions = {i: coordinator.index.slots[i].version for i in range(6)}
    coordinator.close()
    base = FsspecStore.from_url(url) if url.startswith("memory://") else LocalStore(url)
    store = Store.open(_FullDisk(base))
    coordinator = Coordinator(_config(url), store)
    _FullDisk.full = True
    try:
        with pytest.raises(BufferError, match="No space left"):
            Writer(store, coordinator).write(token_record(99, "a", H, W))
    finally:
        _FullDisk.full = False
    stats = coordinator.stats()
    assert stats["aborted"] == 1 and stats["ready"] == 5  # only the evicted oldest slot is gone
    for slot in range(1, 6):
        got = read_valid(store, slot, versions[slot])
        assert got is not None and got[1]["token"] == slot + 1
    assert Writer(store, coordinator).write(token_record(100, "a", H, W)) == 0  # the freed slot again
    coordinator.close()


def test_torn_or_overwritten_slots_are_never_served(url):
    coordinator = Coordinator(_config(url, capacity=4))
    _fill(coordinator, 4)
    store = coordinator.store
    old = {i: coordinator.index.slots[i].version for i in range(4)}
    store.arrays["right"][2] = token_record(50, "a", H, W)["right"]  # torn: one array of another write
    assert read_valid(store, 2, old[2]) is None
    assert read_valid(store, 1, old[1]) is not None
    Writer(store, coordinator).write(token_record(60, "a", H, W))  # overwrites the oldest, slot 0
    assert read_valid(store, 0, old[0]) is None  # a reader holding the old version drops it
    reader = Reader(store, coordinator, batch_size=8, prefetch=0)
    for _ in range(10):  # until the torn slot was drawn once
        batch = reader.next_batch(timeout=5)
        assert all(meta["slot"] != 2 for meta in batch["meta"])
        if reader.counts["dropped"]:
            break
    assert reader.counts["dropped"] >= 1  # (twice when drawn twice in one batch)
    stats = coordinator.stats()
    assert stats["failed_validation"] == 1 and stats["ready"] == 3  # the torn slot was freed
    coordinator.close()


def test_no_buffer_inside_a_foreign_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("not a buffer")
    with pytest.raises(BufferError, match="not a replay buffer"):
        Store.open(tmp_path)
    with pytest.raises(BufferError, match="not empty"):
        Coordinator(_config(str(tmp_path)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
