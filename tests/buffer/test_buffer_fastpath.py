"""The store's own chunk I/O (`SlotChunks`, bypassing zarr's Array indexing) against zarr itself:
what the buffer writes, zarr reads back identically, and the other way round, for both codec
chains, on memory:// and a local path."""
from __future__ import annotations

import numpy as np
import pytest
import zarr
from zarr.codecs import ZstdCodec

from buffer import BufferError, Store
from buffer.check import token_record
from buffer.stats import AO_EDGES, DISPARITY_EDGES, _hist
from buffer.store import ATTR, checksum, decode_row
from common.record import NAMES

H, W = 16, 24


def _sample(token: int) -> dict[str, np.ndarray]:
    record = token_record(token, "a", H, W)  # random bytes in every array
    return {name: record[name] for name in NAMES}


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_zarr_reads_what_the_store_writes(url, compression):
    store = Store.create(url, 4, H, W, compression=compression)
    arrays = _sample(1)
    store.write_slot(2, arrays, {"version": 7, "scene": "a"})
    group = zarr.open_group(url, mode="r")
    for name in NAMES:
        got = group[name][2]
        assert got.dtype == arrays[name].dtype
        np.testing.assert_array_equal(got, arrays[name])
        np.testing.assert_array_equal(group[name][1], np.zeros_like(arrays[name]))  # never written: fill value
    assert decode_row(group["meta"][2]) == {"version": 7, "scene": "a"}
    assert decode_row(group["meta"][1]) is None


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_store_reads_what_zarr_writes(url, compression):
    Store.create(url, 4, H, W, compression=compression)
    arrays = _sample(2)
    group = zarr.open_group(url, mode="r+")
    for name in NAMES:
        group[name][3] = arrays[name]
    store = Store.open(url)
    store.write_meta(3, {"version": 5})
    got, meta = store.read_slot(3)
    assert meta == {"version": 5} and store.read_meta(3) == {"version": 5}
    for name in NAMES:
        assert got[name].dtype == arrays[name].dtype and got[name].shape == arrays[name].shape
        np.testing.assert_array_equal(got[name], arrays[name])
        assert checksum(got[name]) == checksum(arrays[name])
    empty, none = store.read_slot(0)  # no chunk yet: zeros and no record
    assert none is None and all(not empty[name].any() for name in NAMES)


def test_uncompressed_chunks_are_the_raw_bytes(tmp_path):
    store = Store.create(tmp_path / "buf", 2, H, W, compression="none")
    arrays = _sample(3)
    store.write_arrays(1, arrays)
    assert (tmp_path / "buf" / "disparity" / "c.1.0.0").read_bytes() == arrays["disparity"].tobytes()


def test_local_chunks_are_written_in_place_and_old_nested_keys_still_work(tmp_path):
    url = str(tmp_path / "buf")
    Store.create(url, 4, H, W, compression="none")
    group = zarr.open_group(url, mode="r+")  # "left" as an older store laid it out: "/" keys
    group.create_array("left", shape=(4, H, W, 3), chunks=(1, H, W, 3), dtype="uint8", compressors=[],
                       fill_value=0, overwrite=True, chunk_key_encoding={"name": "default", "separator": "/"})
    store = Store.open(url)
    for slot, token in ((1, 5), (1, 6), (3, 7)):  # a new chunk, an overwritten one, another new one
        store.write_slot(slot, _sample(token), {"version": token}, checksums=True)
    group = zarr.open_group(url, mode="r")
    for slot, token in ((1, 6), (3, 7)):
        arrays = _sample(token)
        assert decode_row(group["meta"][slot])["xxh3"] == {name: checksum(arrays[name]) for name in NAMES}
        for name in NAMES:
            np.testing.assert_array_equal(group[name][slot], arrays[name])
    assert (tmp_path / "buf" / "left" / "c" / "3" / "0" / "0" / "0").is_file()
    assert sorted(p.name for p in (tmp_path / "buf" / "center").iterdir()) == ["c.1.0.0.0", "c.3.0.0.0", "zarr.json"]
    assert not [p for p in (tmp_path / "buf").rglob("*.partial")]  # no temporary file left behind
    store.write_meta(3, None)  # clearing a row deletes its chunk: zarr reads the empty row
    assert not (tmp_path / "buf" / "meta" / "c.3.0").exists() and store.read_meta(3) is None
    assert decode_row(zarr.open_group(url, mode="r")["meta"][3]) is None and store.read_meta(1)["version"] == 6


def test_checksum_sees_every_byte_and_ignores_layout():
    arrays = _sample(4)
    view = np.asfortranarray(arrays["disparity"])  # same values, other memory layout
    assert checksum(view) == checksum(arrays["disparity"])
    flipped = arrays["disparity"].copy()
    flipped.view(np.uint8)[-1] ^= 1
    assert checksum(flipped) != checksum(arrays["disparity"])


def test_foreign_codec_or_old_schema_is_refused(tmp_path):
    url = str(tmp_path / "buf")
    Store.create(url, 2, H, W)
    group = zarr.open_group(url, mode="r+")
    group.create_array("left", shape=(2, H, W, 3), chunks=(1, H, W, 3), dtype="uint8",
                       compressors=[ZstdCodec()], overwrite=True)
    with pytest.raises(BufferError, match="'left' has codecs"):
        Store.open(url)
    group.attrs[ATTR] = dict(group.attrs[ATTR], schema=1)
    with pytest.raises(BufferError, match="schema 1 but this code reads schema 2"):
        Store.open(url)


def test_histogram_bins_like_numpy_and_drops_nan():
    rng = np.random.default_rng(0)
    values = (rng.random((40, 60)) * 300 - 20).astype(np.float32)  # some below 0, some above 256
    values[0, :3] = [np.nan, np.inf, -np.inf]
    finite = values[np.isfinite(values)]
    expected = np.histogram(np.clip(finite, 0, 255.999), bins=DISPARITY_EDGES)[0]
    expected[[-1, 0]] += 1  # +inf in the last bin, -inf in the first
    got = _hist(values[::2, ::3], DISPARITY_EDGES)  # a strided view, as the writer passes
    sub = values[::2, ::3]
    sub_expected = np.histogram(np.clip(sub[np.isfinite(sub)], 0, 255.999), bins=DISPARITY_EDGES)[0]
    assert got == sub_expected.tolist()  # the NaN at [0, 0] is on the grid
    assert _hist(values, DISPARITY_EDGES) == expected.tolist() and sum(expected) == values.size - 1
    ao = rng.random((8, 8)).astype(np.float16)
    assert _hist(ao, AO_EDGES) == np.histogram(ao.astype(np.float32), bins=AO_EDGES)[0].tolist()
