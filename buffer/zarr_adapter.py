"""The one module that uses zarr internals: the stored (encoded) bytes of one array's chunks.

The buffer's slot I/O (`buffer.chunks`) moves whole encoded chunks past zarr's Array indexing,
which costs milliseconds per slot. What that needs from zarr beyond its public API (a store
path per array, its chunk key encoding, synchronous store I/O, zarr's event loop, where a
local store keeps a chunk's file) lives here and nowhere else, so a zarr release that moves
any of it needs a change in this module only; tests/buffer/test_zarr_adapter.py exercises each
function here against the installed zarr and names the one that broke. Everything else in
the buffer uses zarr's public API (open_group, create_array, array indexing, attributes).

Chunks are addressed by slot: the chunk at grid position (slot, 0, ..., 0), as in an array
chunked one slot per chunk along axis 0. Chunk bytes are what the store holds, after the
array's codec chain (uint8 [n] or bytes in, uint8 [n] out).
"""
from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any, Coroutine, TypeVar

import numpy as np
import zarr

try:
    from zarr.abc.store import SupportsSyncStore
    from zarr.core.buffer import default_buffer_prototype
    from zarr.core.sync import sync
    from zarr.storage import LocalStore
except ImportError as e:  # a zarr release moved them: say where to adapt, not just what is missing
    raise ImportError(f"zarr {zarr.__version__}: buffer/zarr_adapter.py cannot import {e.name} ({e}); this "
                      f"module is the one place that uses zarr internals: adapt it to this zarr release") from e

T = TypeVar("T")
_CONCURRENT_READS = 64  # chunk reads in flight at once in `ArrayChunks.read_many` on a non-local store


def _read_file(file: str) -> bytes | OSError | None:
    """The bytes of `file`, None when there is none, the OSError when it cannot be read."""
    try:
        fd = os.open(file, os.O_RDONLY)
    except FileNotFoundError:
        return None
    except OSError as e:
        return e
    try:
        chunks = []
        while data := os.read(fd, 1 << 20):
            chunks.append(data)
        return b"".join(chunks)
    except OSError as e:
        return e
    finally:
        os.close(fd)


def run(coroutine: Coroutine[Any, Any, T]) -> T:
    """Run `coroutine` on zarr's own event loop (where its stores' async I/O runs) and return its result."""
    return sync(coroutine)


class ArrayChunks:
    """Raw chunk I/O of one zarr v3 array in its own store (so every URL zarr supports works
    and zarr itself reads and writes the same chunks).

    Attributes from the array's metadata: name, dtype (numpy), shape, chunk_shape,
    fill_value, codecs (the codec chain as zarr.json spells it: a tuple of {"name",
    "configuration"} maps), synchronous (the store has synchronous I/O: `read` / `write` /
    `delete` work; every store has the async forms), deletes (the store can delete a chunk),
    in_place (asked for, and the store is a writable local directory).

    in_place: `write` writes a chunk straight into a new file at its key (the old file
    unlinked first), as zarr lays it out, instead of zarr's write-to-temporary-and-rename;
    a reader can then see a partly written chunk."""

    def __init__(self, array: zarr.Array, in_place: bool = False) -> None:
        meta = array.metadata.to_dict()
        self.name = array.basename
        self.dtype = np.dtype(array.dtype)
        self.shape = tuple(array.shape)
        self.chunk_shape = tuple(array.chunks)
        self.fill_value = array.fill_value
        self.codecs = tuple(dict(c) for c in meta["codecs"])
        self._path = array.store_path
        self._encode_key = array.metadata.encode_chunk_key
        self._zeros = (0,) * (len(self.shape) - 1)
        self._prototype = default_buffer_prototype()
        store = self._path.store
        self.synchronous = isinstance(store, SupportsSyncStore)
        self.deletes = bool(store.supports_deletes)
        self.in_place = in_place and isinstance(store, LocalStore) and not store.read_only
        self._folder = Path(store.root) / self._path.path if self.in_place else None
        # a chunk key is HEAD + slot + TAIL ("c." + "7" + ".0.0.0"): what `slot_of` parses
        self._key_parts = tuple(self._encode_key((1,) + self._zeros).split("1", 1))

    def key(self, slot: int) -> str:
        """The store key of the chunk of `slot`, relative to the array (``c.7.0.0.0``)."""
        return self._encode_key((slot,) + self._zeros)

    def _buffer(self, data: bytes | np.ndarray):
        if isinstance(data, np.ndarray):
            return self._prototype.buffer.from_array_like(data.reshape(-1).view(np.uint8))
        return self._prototype.buffer.from_bytes(data)

    @staticmethod
    def _bytes(stored) -> np.ndarray | None:
        return None if stored is None else stored.as_numpy_array()

    def read(self, slot: int) -> np.ndarray | None:
        """The stored bytes of the chunk of `slot` (uint8 [n]), None when there is none."""
        return self._bytes((self._path / self.key(slot)).get_sync(prototype=self._prototype))

    def write(self, slot: int, data: bytes | np.ndarray) -> None:
        """Store `data` (bytes, or a contiguous uint8 array) as the chunk of `slot`."""
        if self._folder is None:
            (self._path / self.key(slot)).set_sync(self._buffer(data))
            return
        file = self._folder / self.key(slot)
        try:  # a new file, not the old one truncated: ext4 flushes a file truncated to 0 on close
            os.unlink(file)
        except FileNotFoundError:
            pass
        try:
            handle = open(file, "wb")
        except FileNotFoundError:  # a key encoding with "/" separators: nested folders
            file.parent.mkdir(parents=True, exist_ok=True)
            handle = open(file, "wb")
        with handle:
            handle.write(data)

    def delete(self, slot: int) -> None:
        """Delete the chunk of `slot` (zarr then reads the fill value there)."""
        (self._path / self.key(slot)).delete_sync()

    def _local_folder(self) -> Path | None:
        """The folder holding the chunk files when the store is a local directory and chunk keys
        have no "/" (one flat folder, ``c.7.0``), else None."""
        store = self._path.store
        if isinstance(store, LocalStore) and "/" not in self.key(0):
            return Path(store.root) / self._path.path
        return None

    def slot_of(self, name: str) -> int | None:
        """The slot whose chunk key `name` is, or None for any other name in the array's folder
        (zarr's metadata, a `c.3.<uuid>.partial` a killed atomic write left, ...)."""
        head, tail = self._key_parts
        if not (name.startswith(head) and name.endswith(tail)):
            return None
        middle = name[len(head):len(name) - len(tail)]
        return int(middle) if middle.isdigit() else None

    def stored_slots(self) -> list[int]:
        """The slots whose chunk exists in the store, in no particular order: one directory
        listing (names only) on a local store, zarr's key listing elsewhere."""
        folder = self._local_folder()
        if folder is not None:
            try:
                names = os.listdir(folder)
            except FileNotFoundError:
                return []
            return [slot for slot in map(self.slot_of, names) if slot is not None]
        prefix = self._path.path + "/"

        async def keys() -> list[str]:
            return [key[len(prefix):] async for key in self._path.store.list_prefix(prefix)]

        listed = sync(keys())
        fs = getattr(self._path.store, "fs", None)   # an fsspec store (s3fs ...): it caches listings,
        if fs is not None:                           # and a cached one hides the chunks written after it
            fs.invalidate_cache()
        return [slot for slot in map(self.slot_of, listed) if slot is not None]

    def stat_stored(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(slots int64 [n], int64 [n, 4] of each one's chunk file's inode, size, mtime and ctime
        in nanoseconds) of every stored chunk, from one directory scan and one stat per file; None
        unless the store is a local directory with flat chunk keys (`stored_slots`' fast case)."""
        folder = self._local_folder()
        if folder is None:
            return None
        slots, stats = [], []
        try:
            entries = os.scandir(folder)
        except FileNotFoundError:
            entries = None
        if entries is not None:
            with entries:
                for entry in entries:
                    slot = self.slot_of(entry.name)
                    if slot is None:
                        continue
                    try:
                        st = entry.stat()
                    except FileNotFoundError:  # deleted since the scan listed it
                        continue
                    slots.append(slot)
                    stats.append((st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns))
        return np.array(slots, np.int64), np.array(stats, np.int64).reshape(-1, 4)

    def read_many(self, slots: list[int]) -> list[np.ndarray | bytes | BaseException | None]:
        """The stored bytes of the chunks of `slots` (uint8 [n] or bytes), None where there is
        none and the exception where one cannot be read, so one unreadable chunk spoils only
        its own slot. A local flat folder is read file by file with plain system calls (zarr's
        per-key path costs several times more); other stores concurrently on zarr's loop,
        every read awaited (nothing left pending)."""
        folder = self._local_folder()
        if folder is not None:
            prefix = f"{folder}{os.sep}"
            return [_read_file(prefix + self.key(slot)) for slot in slots]

        async def every() -> list:
            limit = asyncio.Semaphore(_CONCURRENT_READS)

            async def one(slot: int) -> np.ndarray | None:
                async with limit:
                    return await self.read_async(slot)

            return await asyncio.gather(*(one(slot) for slot in slots), return_exceptions=True)

        return sync(every())

    async def read_async(self, slot: int) -> np.ndarray | None:
        """`read` for any store, on zarr's event loop (`run`)."""
        return self._bytes(await (self._path / self.key(slot)).get(self._prototype))

    async def write_async(self, slot: int, data: bytes | np.ndarray) -> None:
        """`write` for any store, on zarr's event loop (`run`); never in place."""
        await (self._path / self.key(slot)).set(self._buffer(data))

    async def delete_async(self, slot: int) -> None:
        """`delete` for any store, on zarr's event loop (`run`)."""
        await (self._path / self.key(slot)).delete()
