"""The row digest: the columns an index is rebuilt from (`buffer.index.Rows`), kept in the store
so that opening a large local buffer reads only the meta rows changed since it was written.

Reading and decoding every meta row file was most of the time to open a full buffer
(benchmarks/README.md, "Opening a large buffer"). A coordinator writes the digest as it closes
(`refresh`; not with every snapshot: it reads the rows changed since the last digest and stats
every row file, too dear every few seconds): the `Rows` of every held meta row that decodes to
a record with a version, and per row its file's (inode, size, mtime, ctime) in nanoseconds as
stat'ed *before* the row was read, so a row rewritten after its stat never passes for the one
read. On open (`held_rows`) every row file of a local store is stat'ed again (one directory
scan); a row is taken from the digest only when its file's four figures are unchanged and its
recorded mtime and ctime are more than `MARGIN_NS` older than the scan that made the digest (a
rewrite within the file system's timestamp granularity cannot then look unchanged); every other
row (new, rewritten, cleared, damaged) is read and decoded as without a digest, and the damage
scan (`buffer.verify.scan`) judges the rows read and lists every sample array for all rows. So
anything that rewrites or clears meta rows without a coordinator (`nsf buffer verify --repair`,
`Store.write_meta`) leaves the digest safe: its rows fail the stat check. Object stores and
memory:// have no cheap stat: every row is read there and no digest is written.

Layout: the group ``digest`` in the buffer group, one array per `Rows` column (``slot``,
``version``, ``scene``, ``inserted``, ``hist``, ``disparity``, ``ao``) and ``stat`` (int64 [n, 4]),
each one chunk, written before the group attribute ``nsf_digest`` ({"schema", "scanned_ns": unix
nanoseconds of the scan, "scenes": the scene names the codes index, "xxh3": array name -> XXH3-64
of its bytes}). A digest that is missing, of another schema, unreadable or whose arrays do not
match the attribute's checksums (a write cut short) is ignored: every row is read.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from zarr.codecs import BloscCodec

from buffer.index import Rows
from buffer.store import Store, checksum

GROUP = "digest"
ATTR = "nsf_digest"
SCHEMA = 1
MARGIN_NS = 1_000_000_000  # a row file changed less than this before the digest's scan is read again
_COLUMNS = ("slot", "version", "scene", "inserted", "hist", "disparity", "ao")


@dataclass
class Held:
    """The held meta rows of a store. rows: those that decode to a record with a version (and
    histograms of the rows' widths); damaged: slot -> the record or ValueError of every other
    held, non-empty row; stats: int64 [len(rows), 4], each row file's inode, size, mtime and
    ctime (ns) from before it was read (None: not a local store); scanned_ns: unix nanoseconds
    just before the stat scan; from_digest: the rows taken from the digest."""
    rows: Rows
    damaged: dict[int, dict | Exception]
    stats: np.ndarray | None
    scanned_ns: int
    from_digest: int


def _hash(array: np.ndarray) -> int:
    """`checksum` of an array, 0 for an empty one (which has no bytes to hash)."""
    return checksum(array) if array.size else 0


def _load(store: Store) -> tuple[Rows, np.ndarray, int] | None:
    """(rows, their stats, scanned_ns) of the store's digest, or None when there is no valid one."""
    try:
        group = store.group[GROUP]
        attrs = dict(group.attrs.get(ATTR) or {})
        if attrs.get("schema") != SCHEMA:
            return None
        arrays = {name: group[name][...] for name in (*_COLUMNS, "stat")}
        if any(_hash(array) != attrs["xxh3"][name] for name, array in arrays.items()):
            return None
        rows = Rows(*(arrays[name] for name in _COLUMNS[:3]), list(attrs["scenes"]),
                    *(arrays[name] for name in _COLUMNS[3:]))
        n = len(rows.slot)
        if (any(len(arrays[name]) != n for name in arrays) or arrays["stat"].shape != (n, 4)
                or (n and not (0 <= rows.slot.min() and rows.slot.max() < store.capacity))
                or (n and not (0 <= rows.scene.min() and rows.scene.max() < len(rows.scenes)))):
            return None
        return rows, arrays["stat"], int(attrs["scanned_ns"])
    except Exception:  # noqa: BLE001 - no digest, or a damaged one: the rows are read
        return None


def held_rows(store: Store) -> Held:
    """Every held meta row: from the digest where its file is unchanged (local stores), else read."""
    scanned_ns = time.time_ns()
    listing = store.meta_chunks.raw.stat_stored()
    taken = Rows.empty()
    taken_stats = np.zeros((0, 4), np.int64)
    if listing is None:
        slots, stats = np.array(store.meta_chunks.raw.stored_slots(), np.int64), None
    else:
        slots, stats = listing
        inside = (slots >= 0) & (slots < store.capacity)
        slots, stats = slots[inside], stats[inside]
        digest = _load(store)
        if digest is not None:
            rows, recorded, digest_ns = digest
            position = np.full(store.capacity, -1, np.int64)
            position[rows.slot] = np.arange(len(rows.slot))
            at = position[slots]
            fresh = at >= 0
            was = recorded[at[fresh]]
            fresh[fresh] = (was == stats[fresh]).all(1) & (was[:, 2:].max(1) < digest_ns - MARGIN_NS)
            taken, taken_stats = rows.take(at[fresh]), stats[fresh]
            slots, stats = slots[~fresh], stats[~fresh]
    records = store.read_rows(slots.tolist())
    usable = {slot: record for slot, record in records.items() if isinstance(record, dict) and "version" in record}
    damaged = {slot: record for slot, record in records.items() if record is not None and slot not in usable}
    widths = (taken.disparity.shape[1], taken.ao.shape[1]) if len(taken) else None
    read, refused = Rows.of_records(usable, widths)
    damaged.update({slot: usable[slot] for slot in refused})
    if stats is not None:
        row_of = {slot: i for i, slot in enumerate(slots.tolist())}
        stats = np.concatenate([taken_stats, stats[[row_of[slot] for slot in read.slot.tolist()]].reshape(-1, 4)])
    return Held(Rows.join(taken, read), damaged, stats, scanned_ns, len(taken))


def write(store: Store, held: Held) -> None:
    """Store `held` (a local store's: with stats) as the digest, replacing the one there."""
    group = store.group.require_group(GROUP)
    arrays = {name: getattr(held.rows, name) for name in _COLUMNS}
    arrays["stat"] = held.stats
    for name, array in arrays.items():
        target = group.create_array(name, shape=array.shape, dtype=array.dtype, overwrite=True,
                                    chunks=(max(len(array), 1),) + array.shape[1:], fill_value=0,
                                    compressors=[BloscCodec(cname="lz4", clevel=1)])
        target[...] = array
    group.attrs[ATTR] = {"schema": SCHEMA, "scanned_ns": held.scanned_ns, "scenes": list(held.rows.scenes),
                         "xxh3": {name: _hash(array) for name, array in arrays.items()}}


def refresh(store: Store) -> bool:
    """Write the digest of the store's rows now (reading those changed since the last); False
    (nothing written) for a store that is not a local folder, or when the digest vouched for
    every row (rows cleared since stay in it, harmless: their files are gone, and a rewritten
    one is a new file)."""
    held = held_rows(store)
    if held.stats is None or (held.from_digest == len(held.rows) and not held.damaged):
        return False
    write(store, held)
    return True
