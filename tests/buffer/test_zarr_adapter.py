"""buffer/zarr_adapter.py against the installed zarr: every function it has, on every kind of
store the buffer meets. A zarr release that breaks one fails here with its version and the
function's name; fixing that module is the whole upgrade."""
from __future__ import annotations

from contextlib import contextmanager

import fsspec
import numcodecs
import numpy as np
import pytest
import zarr
from zarr.codecs import BloscCodec
from zarr.storage import MemoryStore

from buffer.zarr_adapter import ArrayChunks, run

H, W = 5, 7
SLOTS = 8


@contextmanager
def adapter(function: str):
    """Report any failure inside as one of `function` under this zarr release."""
    try:
        yield
    except Exception as e:  # noqa: BLE001 - an assertion or whatever the new zarr raises
        raise AssertionError(f"zarr {zarr.__version__} broke buffer/zarr_adapter.py {function}: "
                             f"{type(e).__name__}: {e}. That module is the one place using zarr internals: "
                             f"adapt it to this release") from e


# name -> (shape after the slot axis, dtype, compressors, key separator)
ARRAYS = {
    "views": ((H, W, 3), "uint8", [], "."),
    "depth": ((H, W), "float32", [BloscCodec(cname="lz4", clevel=1, shuffle="shuffle")], "."),
    "ao": ((H, W), "float16", [BloscCodec(cname="lz4", clevel=1, shuffle="shuffle")], "/"),
}


def _create(group: zarr.Group) -> None:
    for name, (tail, dtype, compressors, separator) in ARRAYS.items():
        group.create_array(name, shape=(SLOTS,) + tail, chunks=(1,) + tail, dtype=dtype, compressors=compressors,
                           fill_value=0, chunk_key_encoding={"name": "default", "separator": separator},
                           config={"write_empty_chunks": True})


def _value(name: str, seed: int) -> np.ndarray:
    tail, dtype, _, _ = ARRAYS[name]
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 256, tail) if dtype == "uint8" else rng.random(tail)).astype(dtype)


def _encoded(name: str, value: np.ndarray) -> bytes:
    """The chunk bytes the fast path writes: little-endian bytes, Blosc-LZ4 where the array has it."""
    raw = np.ascontiguousarray(value, value.dtype.newbyteorder("<")).tobytes()
    return numcodecs.Blosc(cname="lz4", clevel=1).encode(raw) if ARRAYS[name][2] else raw


def _decoded(name: str, stored: np.ndarray) -> np.ndarray:
    raw = numcodecs.Blosc().decode(stored) if ARRAYS[name][2] else stored.tobytes()
    tail, dtype, _, _ = ARRAYS[name]
    return np.frombuffer(raw, np.dtype(dtype).newbyteorder("<")).reshape(tail)


@pytest.fixture(params=["local", "memory", "fsspec"])
def where(request, tmp_path):
    """(kind, open(mode) -> the same zarr group each time) on zarr's LocalStore (synchronous
    I/O, in-place writes), its MemoryStore (synchronous, nothing on disk) or an fsspec
    memory:// URL (async I/O only, as remote stores)."""
    kind, memory, url = request.param, MemoryStore(), f"memory://nsf-adapter-{tmp_path.name}"

    def open_group(mode: str = "a") -> zarr.Group:
        if kind == "local":
            return zarr.open_group(str(tmp_path / "g"), mode=mode, zarr_format=3)
        return zarr.open_group(store=memory if kind == "memory" else url, mode=mode, zarr_format=3)

    yield kind, open_group
    if kind == "fsspec":
        fsspec.filesystem("memory").rm(f"/nsf-adapter-{tmp_path.name}", recursive=True)


def test_array_metadata(where, tmp_path):
    kind, open_group = where
    group = open_group()
    _create(group)
    for name, (tail, dtype, compressors, separator) in ARRAYS.items():
        with adapter("ArrayChunks.__init__"):
            chunks = ArrayChunks(group[name], in_place=True)
            assert chunks.name == name and chunks.dtype == np.dtype(dtype)
            assert chunks.shape == (SLOTS,) + tail and chunks.chunk_shape == (1,) + tail
            assert chunks.fill_value == 0
            assert chunks.synchronous == (kind != "fsspec") and chunks.deletes
            assert chunks.in_place == (kind == "local")
            assert not ArrayChunks(group[name]).in_place
            assert [c["name"] for c in chunks.codecs] == ["bytes"] + ["blosc"] * len(compressors)
            endian = (chunks.codecs[0].get("configuration") or {}).get("endian")
            assert endian in ((None, "little") if dtype == "uint8" else ("little",))
            if compressors:
                config = chunks.codecs[1]["configuration"]
                assert (config["cname"], config["clevel"], config["shuffle"]) == ("lz4", 1, "shuffle")
                assert config["typesize"] == np.dtype(dtype).itemsize
        with adapter("ArrayChunks.key"):  # zarr v3's default chunk key encoding
            assert chunks.key(3) == separator.join(["c", "3"] + ["0"] * len(tail))
    if kind == "local":
        group["views"][3] = _value("views", 0)
        group["ao"][3] = _value("ao", 0)
        with adapter("ArrayChunks.key"):  # the files zarr wrote are at those keys
            for name in ("views", "ao"):
                assert (tmp_path / "g" / name / ArrayChunks(group[name]).key(3)).is_file()


def test_zarr_writes_the_adapter_reads(where):
    _, open_group = where
    group = open_group()
    _create(group)
    for name in ARRAYS:
        group[name][2] = _value(name, 1)  # zarr's public API
    group = open_group("r")
    for name in ARRAYS:
        chunks = ArrayChunks(group[name])
        with adapter("ArrayChunks.read_async and run"):
            stored = run(chunks.read_async(2))
            assert stored is not None and stored.dtype == np.uint8 and stored.ndim == 1
            np.testing.assert_array_equal(_decoded(name, stored), _value(name, 1))
            assert run(chunks.read_async(4)) is None  # never written
        if chunks.synchronous:
            with adapter("ArrayChunks.read"):
                again = chunks.read(2)
                assert again is not None and again.tobytes() == stored.tobytes()
                assert chunks.read(4) is None


@pytest.mark.parametrize("in_place", [False, True])
def test_the_adapter_writes_zarr_reads(where, tmp_path, in_place):
    kind, open_group = where
    group = open_group()
    _create(group)
    for name in ARRAYS:
        group[name][5] = _value(name, 9)  # an old chunk the writes replace
    for name in ARRAYS:
        chunks = ArrayChunks(group[name], in_place=in_place)
        data = _encoded(name, _value(name, 2))
        with adapter("ArrayChunks.write_async and run"):
            run(chunks.write_async(5, data))
            assert run(chunks.read_async(5)).tobytes() == data  # the bytes round-trip
            run(chunks.write_async(6, np.frombuffer(data, np.uint8)))  # a uint8 array, as the fast path passes
            assert run(chunks.read_async(6)).tobytes() == data
        if chunks.synchronous:
            with adapter("ArrayChunks.write"):
                chunks.write(1, data)
                assert chunks.read(1).tobytes() == data
                chunks.write(7, np.frombuffer(data, np.uint8))
                assert chunks.read(7).tobytes() == data
    reopened = open_group("r")
    for name in ARRAYS:
        written = [5, 6] + ([1, 7] if ArrayChunks(reopened[name]).synchronous else [])
        with adapter("ArrayChunks.write" if in_place else "ArrayChunks.write / write_async"):
            for slot in written:  # zarr's public API reads exactly what was written
                got = reopened[name][slot]
                assert got.dtype == np.dtype(ARRAYS[name][1])
                np.testing.assert_array_equal(got, _value(name, 2))
            np.testing.assert_array_equal(reopened[name][0], np.zeros_like(_value(name, 2)))
    if kind == "local":  # in place or not, no temporary file is left next to the chunks
        assert not [p for p in (tmp_path / "g").rglob("*") if p.is_file() and ".partial" in p.name]


def test_deleted_chunks_read_as_the_fill_value(where):
    _, open_group = where
    group = open_group()
    _create(group)
    for name in ARRAYS:
        group[name][1] = _value(name, 3)
        group[name][2] = _value(name, 3)
        chunks = ArrayChunks(group[name])
        with adapter("ArrayChunks.delete_async and run"):
            run(chunks.delete_async(1))
            assert run(chunks.read_async(1)) is None
            run(chunks.delete_async(4))  # no chunk there: nothing to do
        if chunks.synchronous:
            with adapter("ArrayChunks.delete"):
                chunks.delete(2)
                assert chunks.read(2) is None
                chunks.delete(4)
    reopened = open_group("r")
    for name in ARRAYS:
        gone = [1] + ([2] if ArrayChunks(reopened[name]).synchronous else [])
        with adapter("ArrayChunks.delete / delete_async"):
            for slot in gone:
                np.testing.assert_array_equal(reopened[name][slot], np.zeros_like(_value(name, 3)))


def test_in_place_writes_only_on_a_writable_local_folder(tmp_path):
    group = zarr.open_group(str(tmp_path / "g"), mode="w", zarr_format=3)
    _create(group)
    readonly = zarr.open_group(str(tmp_path / "g"), mode="r")
    with adapter("ArrayChunks.__init__ (in_place)"):
        assert ArrayChunks(group["views"], in_place=True).in_place
        assert not ArrayChunks(readonly["views"], in_place=True).in_place
    chunks = ArrayChunks(group["ao"], in_place=True)
    data = _encoded("ao", _value("ao", 4))
    with adapter("ArrayChunks.write (in place, nested '/' keys)"):
        chunks.write(3, data)  # a "/" key: its folders do not exist yet
        assert (tmp_path / "g" / "ao" / chunks.key(3)).read_bytes() == data
        np.testing.assert_array_equal(zarr.open_group(str(tmp_path / "g"), mode="r")["ao"][3], _value("ao", 4))
