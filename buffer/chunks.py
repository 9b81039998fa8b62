"""`SlotChunks`: a slot's array as one encoded chunk, past zarr's Array indexing.

zarr's per-chunk pipeline costs milliseconds per slot, so the store encodes and decodes a
whole chunk itself with the array's own codec chain (little-endian bytes, then Blosc-LZ4 or
nothing) and moves the encoded bytes through `buffer.zarr_adapter` (the one module that uses
zarr internals); zarr itself reads and writes the same chunks.
"""
from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Iterable

import numcodecs
import numpy as np

from buffer.errors import BufferError
from buffer.zarr_adapter import ArrayChunks, run

if TYPE_CHECKING:
    import zarr

_SHUFFLE = {"noshuffle": numcodecs.Blosc.NOSHUFFLE, "shuffle": numcodecs.Blosc.SHUFFLE,
            "bitshuffle": numcodecs.Blosc.BITSHUFFLE}


def _blosc(codecs: tuple[dict, ...]) -> numcodecs.Blosc | None:
    """The Blosc codec of a chain of bytes (little-endian), then optionally Blosc (None: bytes
    alone); ValueError for any other chain."""
    names = [c.get("name") for c in codecs]
    endian = (codecs[0].get("configuration") or {}).get("endian") if codecs else None
    if names not in (["bytes"], ["bytes", "blosc"]) or endian not in (None, "little"):
        raise ValueError("not bytes (little-endian), then optionally Blosc")
    if len(codecs) == 1:
        return None
    config = codecs[1].get("configuration") or {}
    return numcodecs.Blosc(cname=config["cname"], clevel=config["clevel"], shuffle=_SHUFFLE[config["shuffle"]],
                           blocksize=config.get("blocksize", 0), typesize=config.get("typesize"))


class SlotChunks:
    """Whole-chunk I/O of one zarr v3 array chunked one slot per chunk along axis 0, with the
    codec chain `Store.create` gives it: little-endian bytes, optionally followed by Blosc.

    in_place (sample arrays, not meta rows): on a writable local directory a chunk is
    written straight into a new file at its key (`ArrayChunks`) instead of zarr's
    write-to-temporary-and-rename, which made chunk writes markedly slower (benchmarks/README.md,
    "Figures behind the code"). Readers need no atomic chunk: a chunk read mid-write fails its checksum (or
    its decode) and is dropped, and a writer clears the slot's meta row before it touches
    any chunk, so a crash leaves no row claiming one."""

    def __init__(self, array: zarr.Array, url: str, in_place: bool = False) -> None:
        self.raw = ArrayChunks(array, in_place)
        raw = self.raw
        try:
            self.blosc = _blosc(raw.codecs)
            ours = raw.chunk_shape == (1,) + raw.shape[1:]
        except (ValueError, KeyError):  # another codec chain, or a Blosc configuration lacking a field
            ours = False
        if not ours:
            raise BufferError(f"{url}: array '{raw.name}' has codecs {list(raw.codecs)} and chunks {raw.chunk_shape}; "
                              f"this buffer code reads only stores it created (use a new buffer path)")
        self.dtype = raw.dtype.newbyteorder("<")
        self.shape = raw.shape[1:]
        self.nbytes = int(np.prod(self.shape)) * self.dtype.itemsize
        self.fill = raw.fill_value

    def encode(self, value: np.ndarray) -> bytes | np.ndarray:
        """The stored bytes of a chunk holding `value` (a uint8 view, no copy, without compression)."""
        flat = np.ascontiguousarray(value, dtype=self.dtype).reshape(-1).view(np.uint8)  # [nbytes]
        return flat if self.blosc is None else self.blosc.encode(flat)

    def decode(self, stored: np.ndarray | None) -> np.ndarray:
        """The slot's array (read-only view when uncompressed; the fill value when no chunk)."""
        if stored is None:
            return np.full(self.shape, self.fill, self.dtype)
        raw = stored if self.blosc is None else self.blosc.decode(stored)
        if len(raw) != self.nbytes:
            raise ValueError(f"chunk holds {len(raw)} bytes, expected {self.nbytes}")
        return np.frombuffer(raw, self.dtype).reshape(self.shape)


Stage = list[tuple[SlotChunks, "bytes | np.ndarray | None"]]


def put_chunks(slot: int, stages: Iterable[Stage], direct: bool) -> None:
    """Store encoded chunks of `slot` stage after stage. direct (a store with synchronous I/O,
    such as a local directory): one after another in this thread, since on busy CPUs the
    thread hops of zarr's event loop cost more than concurrent writes save; else the chunks
    of a stage concurrently on zarr's loop (remote stores), one trip for all stages. `stages`
    may be lazy: a direct store encodes each stage just before writing it. A None value
    deletes the chunk."""
    if direct:
        for stage in stages:
            for chunks, value in stage:
                if value is None:
                    chunks.raw.delete(slot)
                else:
                    chunks.raw.write(slot, value)
        return

    async def put() -> None:
        for stage in stages:
            await asyncio.gather(*(chunks.raw.write_async(slot, value) if value is not None
                                   else chunks.raw.delete_async(slot) for chunks, value in stage))

    run(put())


def get_chunks(slot: int, sources: list[SlotChunks], direct: bool) -> list[np.ndarray | None]:
    """The stored bytes of the chunks of `slot` in `sources` (None where absent); `direct` as in `put_chunks`."""
    if direct:
        return [chunks.raw.read(slot) for chunks in sources]

    async def get() -> list[np.ndarray | None]:
        return await asyncio.gather(*(chunks.raw.read_async(slot) for chunks in sources))

    return run(get())
