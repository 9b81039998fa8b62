"""One builder of the job's parts (nsf.job.parts): every caller builds its scene workers and the
learner's source there, the source is one object over a Reader that verifies each sample once
and counts what it verified and what was torn, and local mode's "render one more when starved"
is that object's callback."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import buffer.reader
from buffer import BufferConfig, Coordinator, Writer
from buffer.check import token_record
from common.record import CHECKSUM_ORDER
from nsf.job.parts import open_learner_source

ROOT = Path(__file__).resolve().parents[2]
H, W = 16, 24
# the local runtime, the Ray actors, `nsf train` and the benchmarks that train on a buffer
CALLERS = ("nsf/job/local.py", "nsf/job/cluster/actors.py", "nsf/commands/train.py",
           "benchmarks/ablation.py", "benchmarks/learner.py")
BUILT_BY_THE_BUILDER = {"Reader", "SceneWorker", "BufferSource", "CheckedSource", "CooperativeSource"}


def _called_names(path: Path) -> set[str]:
    """The names of every function or class called in the file (`f(...)`, `mod.f(...)`)."""
    calls = (node.func for node in ast.walk(ast.parse(path.read_text(), filename=str(path)))
             if isinstance(node, ast.Call))
    return {f.id if isinstance(f, ast.Name) else f.attr for f in calls if isinstance(f, (ast.Name, ast.Attribute))}


@pytest.mark.parametrize("caller", CALLERS)
def test_every_caller_builds_the_learners_source_and_workers_with_the_builder(caller):
    called = _called_names(ROOT / caller)
    assert not called & BUILT_BY_THE_BUILDER, f"{caller} builds {sorted(called & BUILT_BY_THE_BUILDER)} by hand"
    assert "open_learner_source" in called, f"{caller} does not use nsf.job.parts.open_learner_source"


def test_the_runtimes_build_scene_workers_with_the_builder():
    for caller in ("nsf/job/local.py", "nsf/job/cluster/actors.py", "benchmarks/ablation.py"):
        assert "open_worker" in _called_names(ROOT / caller), caller


def _corrupt_chunk(folder: Path, array: str, slot: int) -> None:
    """Flip 8 bytes in the middle of the chunk file of `slot` in `array` (its length unchanged)."""
    (chunk,) = (folder / array).glob(f"c.{slot}.*")
    data = bytearray(chunk.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])
    chunk.write_bytes(bytes(data))


def _buffer(tmp_path: Path, capacity: int, min_fill: int = 1, **config) -> tuple[Coordinator, Writer]:
    """A new buffer of H x W samples at tmp_path/buf: its coordinator and a writer into it."""
    coordinator = Coordinator(BufferConfig(url=str(tmp_path / "buf"), capacity=capacity, height=H, width=W,
                                           min_fill=min_fill, seed=0, **config))
    return coordinator, Writer(coordinator.store, coordinator)


def test_a_torn_sample_is_counted_once_and_every_sample_hashed_once(tmp_path, monkeypatch):
    folder = tmp_path / "buf"
    coordinator, writer = _buffer(tmp_path, 6, compression="none")
    for token in range(1, 7):
        writer.write(token_record(token, "hall", H, W))
    _corrupt_chunk(folder, "left", 3)                  # slot 3's bytes are no longer those committed

    hashed = []
    real = buffer.reader.checksum
    monkeypatch.setattr(buffer.reader, "checksum", lambda array: hashed.append(1) or real(array))
    source = open_learner_source(coordinator.store, coordinator, batch_size=4, prefetch=0)
    batches = 30
    for _ in range(batches):                           # until slot 3 was drawn (then never again)
        batch = source.next_batch(timeout=10)
        assert 3 not in [meta["slot"] for meta in batch["meta"]]
    counts = source.reader.counts
    assert counts["torn"] == 1 and counts["dropped"] == 1
    assert counts["verified"] == 4 * batches
    # one hash per array of each read (the torn read stops at its first bad array), none after it
    assert len(hashed) <= counts["reads"] * len(CHECKSUM_ORDER)
    assert len(hashed) >= (counts["reads"] - 1) * len(CHECKSUM_ORDER) + 1
    stats = source.stats()
    assert (stats["verified_samples"], stats["torn_samples"]) == (4 * batches, 1)
    assert stats["reader"] == {"batches": batches, "reads": counts["reads"], "dropped": 1}
    assert stats["failed_validation"] == 1 and stats["quarantined"] == [3] and "time" not in stats
    source.close()
    coordinator.close()


def test_a_sample_overwritten_after_it_was_sampled_is_dropped_but_not_torn(tmp_path):
    coordinator, writer = _buffer(tmp_path, 2)
    for token in (1, 2):
        writer.write(token_record(token, "hall", H, W))
    source = open_learner_source(coordinator.store, coordinator, batch_size=1, prefetch=0)
    sample = coordinator.sample

    def sample_then_overwrite(batch_size, timeout=None):
        """The pairs drawn, then a writer overwrites their slots before the reader reads them."""
        pairs = sample(batch_size, timeout=timeout)
        if source.reader.counts["reads"] == 0:
            while not all(coordinator.index.slots[slot].version != version for slot, version in pairs):
                writer.write(token_record(9, "hall", H, W))
        return pairs

    coordinator.sample = sample_then_overwrite
    source.next_batch(timeout=10)
    counts = source.reader.counts
    assert counts["dropped"] == 1 and counts["torn"] == 0 and counts["verified"] == 1
    source.close()
    coordinator.close()


def test_a_starved_source_calls_back_until_a_batch_can_be_sampled(tmp_path):
    coordinator, writer = _buffer(tmp_path, 8, min_fill=3)
    written = []

    def produce_one() -> None:
        written.append(writer.write(token_record(len(written) + 1, "hall", H, W)))

    silent = open_learner_source(coordinator.store, coordinator, batch_size=2, prefetch=0)
    with pytest.raises(TimeoutError):                  # no callback: the empty buffer stays below min_fill
        silent.next_batch(timeout=0.3)
    silent.close()
    source = open_learner_source(coordinator.store, coordinator, batch_size=2, prefetch=0, starved=produce_one)
    batch = source.next_batch(timeout=30)              # the callback fills it to min_fill, one at a time
    assert len(written) == 3 and len(batch["meta"]) == 2
    source.close()
    coordinator.close()
