"""`Store`: the replay buffer's Zarr v3 group — schema, slot-level array and meta-row I/O.

Layout (N = capacity, H x W pixels, M = meta row bytes), one chunk per slot, no sharding (a
shard is rewritten whole, so concurrent writers of neighbouring slots would lose data):

    one array per field of the triplet record (`common.record.ARRAYS`), (N,) + its shape at H x W,
    in its dtype: left, center, right (N,H,W,3) uint8; disparity (N,H,W) float32; ao float16
    meta      (N,M)   uint8 (length-prefixed msgpack)
    snapshot  (S,)    uint8 (length-prefixed msgpack of the counters)

Chunk keys use zarr v3's default encoding with the "." separator (``left/c.7.0.0.0`` is slot
7), so a local store is one flat folder per array: writing a slot creates no directories
(the "/" separator nests up to four folders per chunk, and creating them was a large share of
a slot's first write (benchmarks/README.md, "Figures behind the code")).
Stores made with "/" open and work the same (the key encoding is read from zarr's metadata).

A meta row is a little-endian uint32 payload length followed by a msgpack map; length 0 means
the slot holds nothing (free, or being written), and so does a missing row chunk (zeros).
The group attribute ``nsf_buffer`` declares the schema version, capacity, sample size, meta
row bytes, compression and the checksum (XXH3-64 of each array's bytes). A row written with
checksums holds them as ``xxh3`` (array name -> `checksum`, in `common.record.CHECKSUM_ORDER`).

Slot I/O bypasses zarr's Array indexing (its per-chunk pipeline costs milliseconds per slot):
`buffer.chunks` encodes and decodes a whole chunk with the array's own codec chain (bytes, then
Blosc-LZ4 or nothing) and moves it through the array's own zarr store with `buffer.zarr_adapter`,
the one module that uses zarr internals; this one uses zarr's public API only.
"""
from __future__ import annotations

import os
import struct
import time
from pathlib import Path
from typing import Any, Iterator

import msgpack
import numpy as np
import xxhash
import zarr
from zarr.codecs import BloscCodec

from buffer.chunks import SlotChunks, Stage, get_chunks, put_chunks
from buffer.errors import BufferError
from common.record import ARRAYS, CHECKSUM_ORDER, NAMES, layout_problem

SCHEMA_VERSION = 2  # 2: XXH3-64 checksums (1: CRC-32C)
ATTR = "nsf_buffer"
SNAPSHOT_BYTES = 1 << 20
CHECKSUM_KEY = "xxh3"  # meta key of a row's checksums (array name -> `checksum`)
_LEN = struct.Struct("<I")


def checksum(array: np.ndarray) -> int:
    """XXH3-64 of an array's C-order bytes (no copy when contiguous): a 64-bit integrity hash
    at memory speed, several times faster than CRC-32C, which cost as much as reading the
    sample (benchmarks/README.md, "Figures behind the code")."""
    return xxhash.xxh3_64_intdigest(memoryview(np.ascontiguousarray(array)).cast("B"))


def encode_row(record: dict | None, row_bytes: int) -> np.ndarray:
    """A msgpack record as one meta row (uint8 [row_bytes]); None gives the empty row."""
    row = np.zeros(row_bytes, np.uint8)
    if record is None:
        return row
    payload = msgpack.packb(record, use_bin_type=True)
    if len(payload) + _LEN.size > row_bytes:
        raise BufferError(f"meta record of {len(payload)} bytes does not fit a {row_bytes}-byte meta row; "
                          f"create the buffer with a larger meta_bytes")
    row[:_LEN.size] = np.frombuffer(_LEN.pack(len(payload)), np.uint8)
    row[_LEN.size:_LEN.size + len(payload)] = np.frombuffer(payload, np.uint8)
    return row


def decode_row(row: np.ndarray, frozen: bool = False) -> dict | None:
    """Inverse of `encode_row`; raises ValueError for a row that is not a valid record. frozen:
    arrays come back as tuples, not lists (what the index keeps: `buffer.index._frozen`; the
    rebuild of a full buffer decodes 100,000 rows, and lists made then copied cost as much as the
    decoding). The row is read in place, not copied."""
    data = memoryview(np.ascontiguousarray(row)).cast("B")
    (length,) = _LEN.unpack_from(data)
    if length == 0:
        return None
    if length + _LEN.size > len(data):
        raise ValueError(f"length prefix {length} exceeds the row")
    record = msgpack.unpackb(data[_LEN.size:_LEN.size + length], raw=False, use_list=not frozen)
    if not isinstance(record, dict):
        raise ValueError("payload is not a map")
    return record


def _describe(schema: dict) -> str:
    return (f"schema {schema.get('schema')}, capacity {schema.get('capacity')}, "
            f"height {schema.get('height')}, width {schema.get('width')}, meta_bytes {schema.get('meta_bytes')}")


def _check_new_folder(name: str, folder: Path) -> None:
    """BufferError unless a buffer can be created in the local `folder` (new, or empty)."""
    if folder.is_file():
        raise BufferError(f"{name} is a file, not a buffer: point the buffer at a new folder or an existing buffer")
    if folder.is_dir() and any(folder.iterdir()):
        if (folder / "zarr.json").exists():
            raise BufferError(f"{name}: a store already exists there; open it, or pick another path")
        raise BufferError(f"{name}: the folder exists and is not empty; a buffer needs a new or empty folder")
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        raise BufferError(f"{name}: {existing} is a file, not a folder; point the buffer at a path under a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise BufferError(f"{name}: cannot create the buffer, {existing} is not writable; pick a writable path")


class Store:
    """An opened buffer group. Thread-safe for slot I/O (each call touches whole chunks)."""

    def __init__(self, group: zarr.Group, url: str) -> None:
        self.url = url
        self.group = group
        schema = dict(group.attrs.get(ATTR) or {})
        self.schema = schema
        self.capacity = int(schema["capacity"])
        self.height = int(schema["height"])
        self.width = int(schema["width"])
        self.meta_bytes = int(schema["meta_bytes"])
        self.compression = str(schema["compression"])
        config = {"write_empty_chunks": True}
        try:
            self.arrays = {name: group[name].with_config(config) for name in NAMES}
            self.meta = group["meta"].with_config(config)
            self.snapshot = group["snapshot"].with_config(config)
        except KeyError as e:
            raise BufferError(f"{url}: buffer group lacks array {e}; the store is damaged or not a buffer") from None
        self.chunks = {name: SlotChunks(array, url, in_place=True) for name, array in self.arrays.items()}
        self.meta_chunks = SlotChunks(self.meta, url)
        self.direct = self.meta_chunks.raw.synchronous  # local directory, zarr's MemoryStore

    # -- opening ---------------------------------------------------------------------------
    @staticmethod
    def _location(url: Any, storage_options: dict | None) -> dict:
        if not isinstance(url, (str, Path)):
            return {"store": url}  # an already-built zarr store object
        url = str(url)
        if url.startswith("file://"):  # a local path: zarr's LocalStore writes chunks atomically
            return {"store": url[len("file://"):]}
        if "://" in url:
            return {"store": url, "storage_options": storage_options or None}
        return {"store": url}

    @classmethod
    def create(cls, url: Any, capacity: int, height: int, width: int, *, compression: str = "none",
               meta_bytes: int = 4096, storage_options: dict | None = None) -> "Store":
        """Create an empty buffer; BufferError if a store, or any local file, is already there."""
        name = str(url)
        if compression not in ("lz4", "none"):
            raise BufferError(f"{name}: compression must be lz4 or none, got {compression!r}")
        local = cls._location(url, storage_options)["store"]
        if isinstance(local, str) and "://" not in local:
            _check_new_folder(name, Path(local))
        schema = {"schema": SCHEMA_VERSION, "checksum": "xxh3_64", "capacity": int(capacity),
                  "height": int(height), "width": int(width), "meta_bytes": int(meta_bytes),
                  "compression": compression, "created": time.time()}
        try:
            group = zarr.open_group(mode="w-", zarr_format=3,
                                    attributes={ATTR: schema}, **cls._location(url, storage_options))
        except (FileExistsError, zarr.errors.ContainsGroupError, zarr.errors.ContainsArrayError):
            raise BufferError(f"{name}: a store already exists there; open it, or pick another path") from None
        except OSError as e:
            raise BufferError(f"{name}: cannot create the buffer ({e}); check the path and free space") from None
        except Exception as e:  # noqa: BLE001 - a remote store's client errors (botocore's are no OSErrors)
            raise BufferError(f"{name}: cannot create the buffer ({str(e).splitlines()[0]}); check the URL and its "
                              f"storage options (endpoint, credentials)") from None

        def compressors(dtype: str) -> list:
            if compression == "none":
                return []
            shuffle = "noshuffle" if np.dtype(dtype).itemsize == 1 else "shuffle"
            return [BloscCodec(cname="lz4", clevel=1, shuffle=shuffle)]

        def make(array_name: str, shape: tuple[int, ...], dtype: str) -> None:
            group.create_array(array_name, shape=shape, chunks=(1,) + shape[1:] if len(shape) > 1 else shape,
                               dtype=dtype, compressors=compressors(dtype), fill_value=0,
                               chunk_key_encoding={"name": "default", "separator": "."},
                               config={"write_empty_chunks": True})

        try:
            for spec in ARRAYS:
                make(spec.name, (capacity,) + spec.shape(height, width), spec.dtype)
            make("meta", (capacity, meta_bytes), "uint8")
            make("snapshot", (SNAPSHOT_BYTES,), "uint8")
        except OSError as e:
            raise BufferError(f"{name}: cannot create the buffer arrays ({e}); check free space") from None
        return cls(group, name)

    @classmethod
    def open(cls, url: Any, *, storage_options: dict | None = None, read_only: bool = False,
             expect: dict | None = None) -> "Store":
        """Open an existing buffer. `expect` (capacity/height/width/meta_bytes) must match."""
        name = str(url)
        try:
            group = zarr.open_group(mode="r" if read_only else "r+", zarr_format=3,
                                    **cls._location(url, storage_options))
        except FileNotFoundError:  # zarr's "no group here" is one too
            raise BufferError(f"{name}: not a replay buffer (nothing there); pass a buffer folder written by "
                              f"`nsf run` (WORKSPACE/buffers/NAME)") from None
        except Exception as e:  # noqa: BLE001 - a remote store's client errors (botocore's are no OSErrors)
            raise BufferError(f"{name}: cannot open the buffer ({str(e).splitlines()[0]}); check the URL and its "
                              f"storage options (endpoint, credentials)") from None
        schema = group.attrs.get(ATTR)
        if not isinstance(schema, dict):
            raise BufferError(f"{name}: a Zarr store but not a replay buffer (it has no buffer schema)")
        if schema.get("schema") != SCHEMA_VERSION:
            raise BufferError(f"{name}: buffer schema {schema.get('schema')} but this code reads schema "
                              f"{SCHEMA_VERSION}; use a new buffer path")
        if expect:
            wanted = dict(schema, **expect)
            if any(schema.get(k) != v for k, v in expect.items()):
                raise BufferError(f"{name}: store holds {_describe(schema)} but the config asks for "
                                  f"{_describe(wanted)}; use another path or match the config")
        return cls(group, name)

    @classmethod
    def _group_exists(cls, config) -> bool:
        try:
            zarr.open_group(mode="r", zarr_format=3, **cls._location(config.url, config.storage_options or None))
        except Exception:  # noqa: BLE001 - nothing readable there
            return False
        return True

    @staticmethod
    def _expect(config) -> dict:
        return {"capacity": config.capacity, "height": config.height, "width": config.width,
                "meta_bytes": config.meta_bytes}

    @classmethod
    def open_or_create(cls, config) -> "Store":
        """The store of a `BufferConfig`: opened if it exists (shape checked), else created."""
        options = config.storage_options or None
        if not cls._group_exists(config):
            return cls.create(config.url, config.capacity, config.height, config.width,
                              compression=config.compression, meta_bytes=config.meta_bytes,
                              storage_options=options)
        return cls.open(config.url, storage_options=options, expect=cls._expect(config))

    @classmethod
    def check(cls, config) -> None:
        """BufferError unless `open_or_create(config)` can succeed, creating and changing nothing:
        an existing store is opened read-only and its shape compared with the config; a local
        path must be a new or empty folder under a writable one (a remote URL with no store yet is
        only checked when it is created)."""
        options = config.storage_options or None
        if cls._group_exists(config):
            cls.open(config.url, storage_options=options, read_only=True, expect=cls._expect(config))
            return
        local = cls._location(config.url, options)["store"]
        if isinstance(local, str) and "://" not in local:
            _check_new_folder(str(config.url), Path(local))

    # -- slot I/O --------------------------------------------------------------------------
    def _check_slot(self, slot: int) -> int:
        if not 0 <= slot < self.capacity:
            raise BufferError(f"{self.url}: slot {slot} out of range [0, {self.capacity})")
        return int(slot)

    def check_arrays(self, arrays: dict) -> None:
        """Raise BufferError unless `arrays` holds every array with this store's shape and dtype."""
        problem = layout_problem(arrays, self.height, self.width)
        if problem is not None:
            raise BufferError(f"{self.url}: {problem[1]}")

    def write_arrays(self, slot: int, arrays: dict[str, np.ndarray]) -> int:
        """Write every sample array of `slot`; returns the raw bytes written."""
        slot = self._check_slot(slot)
        self.check_arrays(arrays)
        put_chunks(slot, [self._encode_arrays(arrays)], self.direct)
        return sum(arrays[name].nbytes for name in NAMES)

    def _encode_arrays(self, arrays: dict[str, np.ndarray]) -> Stage:
        return [(self.chunks[name], self.chunks[name].encode(arrays[name])) for name in CHECKSUM_ORDER]

    def _encode_row(self, record: dict | None) -> Stage:
        """The stage that writes the meta row of `record`. None (clear) deletes the row's chunk
        where the store can (zarr then reads the fill value 0: the empty row), so the next row
        is written to a free name: replacing a file by rename makes ext4 flush the new one,
        which costs many times the write itself (benchmarks/README.md, "Figures behind the code")."""
        if record is None and self.meta_chunks.raw.deletes:
            return [(self.meta_chunks, None)]
        return [(self.meta_chunks, self.meta_chunks.encode(encode_row(record, self.meta_bytes)))]

    def write_meta(self, slot: int, record: dict | None) -> None:
        """Write the meta row of `slot` (None clears it: the slot then holds nothing)."""
        put_chunks(self._check_slot(slot), [self._encode_row(record)], self.direct)

    def write_slot(self, slot: int, arrays: dict[str, np.ndarray], record: dict, *, checksums: bool = False) -> int:
        """The whole write protocol: clear the meta row, write the arrays, then the meta row.
        Returns the raw array bytes. The clearing write is what lets a rebuilt index trust a
        meta row: a writer killed after it leaves an empty row, never the row of the sample
        it was overwriting (whose arrays it may have half replaced). checksums: add ``xxh3``
        (array name -> `checksum`) to the row; on a direct store each array is hashed just
        after its chunk is written, while the write has left it in the CPU cache (faster than
        hashing it from memory later)."""
        slot = self._check_slot(slot)
        self.check_arrays(arrays)
        hashes: dict[str, int] = {}

        def hashed(name: str) -> None:
            if checksums:
                hashes[name] = checksum(arrays[name])

        def row() -> Stage:  # after every array: it holds their hashes
            return self._encode_row(dict(record, **{CHECKSUM_KEY: hashes}) if checksums else record)

        def direct_stages() -> Iterator[Stage]:  # lazily: write, hash, next
            yield self._encode_row(None)
            for name in CHECKSUM_ORDER:
                yield [(self.chunks[name], self.chunks[name].encode(arrays[name]))]
                hashed(name)  # resumed once the chunk is written: the array is still in cache
            yield row()

        if self.direct:
            put_chunks(slot, direct_stages(), True)
        else:  # hash every array, then one trip to zarr's loop (a stage's chunks go concurrently)
            for name in CHECKSUM_ORDER:
                hashed(name)
            stages = [self._encode_row(None), self._encode_arrays(arrays), row()]
            put_chunks(slot, stages, False)
        return sum(arrays[name].nbytes for name in NAMES)

    def _decode(self, slot: int, row: np.ndarray) -> dict | None:
        try:
            return decode_row(row)
        except Exception as e:  # noqa: BLE001 - msgpack raises several types
            raise BufferError(f"{self.url}: meta row of slot {slot} is corrupt ({e}); "
                              f"the slot will be treated as free") from None

    def read_meta(self, slot: int) -> dict | None:
        """The record of `slot` or None when empty; BufferError for a corrupt row."""
        slot = self._check_slot(slot)
        (row,) = get_chunks(slot, [self.meta_chunks], self.direct)
        return self._decode(slot, self.meta_chunks.decode(row))

    def read_slot(self, slot: int) -> tuple[dict[str, np.ndarray], dict | None]:
        """(arrays, meta record) of one slot; unvalidated. Uncompressed arrays are read-only
        views of the fetched bytes. (Fetching several slots at once is slower: their decoding
        contends for the CPU.)"""
        slot = self._check_slot(slot)
        sources = [self.chunks[name] for name in NAMES] + [self.meta_chunks]
        stored = get_chunks(slot, sources, self.direct)
        values = {name: chunks.decode(value) for name, chunks, value in zip(NAMES, sources, stored)}
        return values, self._decode(slot, self.meta_chunks.decode(stored[-1]))

    def read_meta_rows(self) -> list[dict | None | Exception]:
        """Every slot's record: a dict (its arrays as tuples: `decode_row` frozen), None (empty)
        or the ValueError of a row that cannot be read or decoded (a truncated chunk, say): each row on its own, so one damaged row
        spoils no other. Only the rows the store holds are read, found by one listing: on a
        local folder that is a directory listing and a plain read per row file, where zarr's
        indexing of the whole array cost seconds per 10,000 slots, held or not."""
        out: list[dict | None | Exception] = [None] * self.capacity
        for slot, record in self.read_rows(self.meta_chunks.raw.stored_slots()).items():
            out[slot] = record
        return out

    def read_rows(self, slots) -> dict[int, dict | None | Exception]:
        """slot -> record of the meta rows of `slots` (those in range), as `read_meta_rows`."""
        slots = [int(slot) for slot in slots if 0 <= slot < self.capacity]
        return {slot: self.decode_stored_row(stored) for slot, stored in zip(slots, self.meta_chunks.raw.read_many(slots))}

    def decode_stored_row(self, stored) -> dict | None | ValueError:
        """The record in a meta row chunk's stored bytes (arrays as tuples; None: no chunk, or an empty row), or
        the ValueError saying why it is none (an exception from reading it, a bad length, not
        msgpack)."""
        if isinstance(stored, BaseException):
            return ValueError(f"cannot read the row ({stored})")
        try:
            return decode_row(self.meta_chunks.decode(stored), frozen=True)
        except Exception as e:  # noqa: BLE001 - msgpack raises several types
            return ValueError(str(e))

    def stored_slots(self, name: str) -> set[int]:
        """The slots whose chunk of sample array `name` exists in the store (one listing)."""
        return set(self.chunks[name].raw.stored_slots())

    def write_snapshot(self, snapshot: dict) -> None:
        self.snapshot[:] = encode_row(snapshot, SNAPSHOT_BYTES)

    def read_snapshot(self) -> dict | None:
        try:
            return decode_row(self.snapshot[:])
        except Exception:  # noqa: BLE001 - a damaged snapshot only loses counters
            return None

    def describe(self) -> dict:
        return {"url": self.url, "capacity": self.capacity, "height": self.height, "width": self.width,
                "compression": self.compression, "meta_bytes": self.meta_bytes, "schema": SCHEMA_VERSION}
