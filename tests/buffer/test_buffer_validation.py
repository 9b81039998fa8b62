"""Bad records never enter the buffer (one rejection per reason, counted per scene and reason),
and a chunk damaged on disk is caught by its checksum, quarantined and never sampled again."""
from __future__ import annotations

import json

import numpy as np
import pytest

from buffer import BufferConfig, Coordinator, CoordinatorClient, CoordinatorServer, Reader, RecordRejected, Writer
from buffer.check import token_record
from buffer.reader import read_valid
from factory.scenes.synth import make_scene
from factory.triplets.config import TripletConfig
from factory.triplets.worker import SceneWorker
from nsf.cli import main
from nsf.job.hub import JobHub
from nsf.job.local import Producer

H, W = 16, 24


def _config(url: str, **kw) -> BufferConfig:
    return BufferConfig(**{"url": url, "capacity": 6, "height": H, "width": W, "min_fill": 1, "seed": 0, **kw})


def _spoil(record: dict, reason: str) -> dict:
    """`record` with one defect of `reason`."""
    if reason == "missing_array":
        del record["ao"]
    elif reason == "wrong_dtype":
        record["disparity"] = record["disparity"].astype(np.float64)
    elif reason == "wrong_shape":
        record["left"] = record["left"][:, :-1]
    elif reason == "nan_disparity":
        record["disparity"][3, 4] = np.nan
    elif reason == "infinite_disparity":
        record["disparity"][5, 6] = np.inf
    elif reason == "negative_disparity":
        record["disparity"][1, 2] = -0.5
    elif reason == "ao_out_of_range":
        record["ao"][2, 2] = 1.25
    elif reason == "flat_image":
        record["right"][:] = (90, 120, 200)
    return record


REASONS = ("missing_array", "wrong_dtype", "wrong_shape", "nan_disparity", "infinite_disparity",
           "negative_disparity", "ao_out_of_range", "flat_image")


@pytest.mark.parametrize("reason", REASONS)
def test_each_bad_record_is_rejected_with_its_reason(tmp_path, reason):
    coordinator = Coordinator(_config(str(tmp_path / "buf")))
    try:
        writer = Writer(coordinator.store, coordinator)
        with pytest.raises(RecordRejected) as err:
            writer.write(_spoil(token_record(7, "hall", H, W), reason))
        message = str(err.value)
        assert err.value.reason == reason and reason in message and "'hall'" in message
        assert "\n" not in message and "nothing of it was stored" in message
        stats = coordinator.stats()
        assert (stats["leases"], stats["ready"], stats["rejected"]) == (0, 0, 1)  # no slot was touched
        assert stats["rejected_reasons"] == {reason: 1}
        assert stats["scenes"]["hall"]["rejected_reasons"] == {reason: 1}
        assert coordinator.store.read_meta_rows() == [None] * 6  # nothing of it in the store
        assert writer.write(token_record(8, "hall", H, W)) == 0  # the writer carries on
    finally:
        coordinator.close()


def test_values_at_the_limits_are_accepted(tmp_path):
    coordinator = Coordinator(_config(str(tmp_path / "buf")))
    record = token_record(3, "hall", H, W)
    record["disparity"][0, 1] = 0.0
    record["ao"][0, 1], record["ao"][0, 2], record["ao"][0, 3] = 0.0, -0.0, 1.0
    record["left"][1:] = record["left"][0, 0]  # one pixel row differs: not flat
    assert Writer(coordinator.store, coordinator).write(record) == 0
    coordinator.close()


def test_rejections_counted_per_scene_and_reason_across_a_served_coordinator(tmp_path, capsys):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(_config(url))
    server = CoordinatorServer(coordinator)
    try:
        client = CoordinatorClient(server.address, server.authkey)
        writer = Writer(coordinator.store, client)
        for scene, reason in [("hall", "flat_image"), ("hall", "flat_image"), ("hall", "nan_disparity"),
                              ("yard", "ao_out_of_range")]:
            with pytest.raises(RecordRejected):
                writer.write(_spoil(token_record(1, scene, H, W), reason))
        writer.write(token_record(2, "yard", H, W))
        client.close()
    finally:
        server.close()
        coordinator.close()
    assert main(["stats", url, "--json"]) == 0  # from the store's snapshot
    stats = json.loads(capsys.readouterr().out)
    assert stats["rejected"] == 4
    assert stats["rejected_reasons"] == {"ao_out_of_range": 1, "flat_image": 2, "nan_disparity": 1}
    assert stats["scenes"]["hall"]["rejected_reasons"] == {"flat_image": 2, "nan_disparity": 1}
    assert stats["scenes"]["yard"]["rejected_reasons"] == {"ao_out_of_range": 1}
    assert stats["scenes"]["hall"]["rejected"] == 3 and stats["ready"] == 1
    assert main(["stats", url]) == 0
    table = capsys.readouterr().out
    assert "4 (ao_out_of_range 1, flat_image 2," in table  # the overview (its cell may wrap there)
    rows = {tuple(cell.strip() for cell in line.strip("│").split("│")) for line in table.splitlines()}
    assert {("hall", "flat_image", "2"), ("hall", "nan_disparity", "1"), ("yard", "ao_out_of_range", "1")} <= rows


class _BlankingWorker:
    """A real scene worker whose triplets on the chosen calls have their left view blanked to
    one grey after the factory's gate passed them (damage between render and write): the
    buffer must refuse those."""

    def __init__(self, worker: SceneWorker, blank_calls: set[int]) -> None:
        self.worker = worker
        self.blank_calls = blank_calls
        self.calls = 0

    def next_triplet(self) -> dict:
        record = self.worker.next_triplet()
        if self.calls in self.blank_calls:
            record["left"][:] = 128
        self.calls += 1
        return record

    def stats(self) -> dict:
        return self.worker.stats()


def test_the_job_producer_drops_a_rejected_triplet_and_goes_on(tmp_path, capsys):
    root = tmp_path / "scenes" / "fwd"
    make_scene(root, "fwd", layout="forward", n_views=5, width=40, height=32, seed=1)
    triplets = TripletConfig(height=24, width=32, disparity_range=(2.0, 6.0))
    worker = _BlankingWorker(SceneWorker(root, triplets, seed=0, renderer="exact"), blank_calls={1})   # the 2nd
    hub = JobHub(BufferConfig(url=str(tmp_path / "buf"), capacity=6, height=24, width=32, min_fill=1), {})
    try:
        hub.register_worker("fwd#0", "fwd", {})
        producer = Producer(hub, {"fwd#0": worker})
        assert producer.produce(3) == 2 and producer.pending is None and worker.calls == 3
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "flat_image" in err[0] and "'fwd'" in err[0]
        stats = hub.coordinator.stats()
        assert stats["ready"] == 2 and stats["scenes"]["fwd"]["rejected_reasons"] == {"flat_image": 1}
    finally:
        hub.close()


def _corrupt_chunk(folder, array: str, slot: int) -> None:
    """Flip bytes in the middle of the chunk file of `slot` in `array` (its length unchanged)."""
    (chunk,) = (folder / array).glob(f"c.{slot}.*")
    data = bytearray(chunk.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])
    chunk.write_bytes(bytes(data))


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_corrupted_chunk_is_quarantined_and_never_sampled(tmp_path, capsys, compression):
    folder = tmp_path / "buf"
    config = _config(str(folder), compression=compression)
    coordinator = Coordinator(config)
    writer = Writer(coordinator.store, coordinator)
    for token in range(1, 7):
        writer.write(token_record(token, "hall", H, W))
    version = coordinator.index.slots[3].version
    _corrupt_chunk(folder, "disparity", 3)
    assert read_valid(coordinator.store, 3, version) is None  # the checksum catches it

    reader = Reader(coordinator.store, coordinator, batch_size=4, prefetch=0)
    served = []
    for _ in range(40):  # the learner carries on: every batch full, the damaged slot never in one
        batch = reader.next_batch(timeout=5)
        served += [meta["slot"] for meta in batch["meta"]]
        assert len(batch["meta"]) == 4 and 3 not in [meta["slot"] for meta in batch["meta"]]
    assert reader.counts["dropped"] == 1 and set(served) == {0, 1, 2, 4, 5}  # drawn once, then never
    stats = coordinator.stats()
    assert stats["quarantined"] == [3] and stats["failed_validation"] == 1 and stats["ready"] == 5
    coordinator.close()

    assert main(["stats", str(folder), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["quarantined"] == [3]
    assert main(["stats", str(folder)]) == 0
    assert "1 (slots 3)" in capsys.readouterr().out

    reopened = Coordinator(config)  # the quarantine outlives a restart (its snapshot)
    assert reopened.stats()["quarantined"] == [3] and not reopened.index.is_current(3, version)
    assert Writer(reopened.store, reopened).write(token_record(9, "hall", H, W)) == 3  # rewritten
    stats = reopened.stats()
    assert stats["quarantined"] == [] and stats["ready"] == 6
    assert read_valid(reopened.store, 3, reopened.index.slots[3].version)[1]["token"] == 9
    reopened.close()
