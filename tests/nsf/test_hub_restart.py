"""A restarted hub (a new JobHub / Coordinator on the same store, as Ray's restart of the hub
actor makes one) never reissues a (slot, version) that a hub before it leased, and keeps the
workers' restart counts and the learner's figures of its run (the buffer's msgpack snapshot)."""
from __future__ import annotations

import time

from buffer import BufferConfig, Coordinator, Writer
from buffer.check import token_record
from buffer.reader import read_valid
from nsf.job.hub import JobHub

H, W = 16, 24


def _config(url: str, capacity: int = 4) -> BufferConfig:
    # no periodic snapshot during the test: what a hub that died between two snapshots left
    return BufferConfig(url=url, capacity=capacity, height=H, width=W, min_fill=1, seed=0, snapshot_seconds=1e6)


def test_a_restarted_coordinator_never_reuses_a_slot_version_pair(tmp_path):
    url = str(tmp_path / "buf")
    first = Coordinator(_config(url))
    Writer(first.store, first).write(token_record(1, "a", H, W))
    Writer(first.store, first).write(token_record(2, "a", H, W))
    in_flight = first.lease("a", timeout=0)          # a writer is writing it when the hub dies
    issued = {tuple(in_flight)} | {(s, v) for s, state, v, _ in first.index_table() if state == "ready"}
    coordinators = [first]
    for _ in range(3):                               # restarted three times, each dying uncommitted leases
        again = Coordinator(_config(url))
        coordinators.append(again)
        leased = again.lease("a", timeout=0)
        assert leased is not None and tuple(leased) not in issued, (leased, sorted(issued))
        issued.add(tuple(leased))
    assert [c.generation for c in coordinators] == [0, 1, 2, 3]
    # the dead hub's writer finishes and commits to the newest: refused, its slot went to another writer
    last = coordinators[-1]
    row = dict(token_record(3, "a", H, W)["meta"], slot=in_flight[0], version=in_flight[1], inserted=time.time(),
               summary={"bytes": 1})
    record = token_record(3, "a", H, W)
    last.store.write_slot(in_flight[0], {k: v for k, v in record.items() if k != "meta"}, row, checksums=True)
    if in_flight[0] == leased[0]:
        assert not last.commit(in_flight[0], in_flight[1], {"bytes": 1})
    # a committed sample of the newest generation is read back under its own id only
    slot = Writer(last.store, last).write(token_record(4, "a", H, W))
    version = {s: v for s, state, v, _ in last.index_table() if state == "ready"}[slot]
    assert (slot, version) not in issued and read_valid(last.store, slot, version) is not None
    for c in coordinators:
        c.close()
    reopened = Coordinator(_config(url))
    assert reopened.generation == 4 and reopened.stats()["generation"] == 4
    reopened.close()


def test_a_restarted_hub_keeps_restart_counts_and_learner_figures_of_its_run(tmp_path):
    config = _config(str(tmp_path / "buf"))
    job = {"name": "t"}
    hub = JobHub(config, job, run_id="run-1")
    assert hub.register_worker("s#0", "s", {"pid": 11, "node": "n"}) == 0
    assert hub.register_worker("s#0", "s", {"pid": 12, "node": "n"}) == 1      # a new process: a restart
    hub.expect_worker("s#1", "s", {"CPU": 1.0})
    hub.heartbeat("s#0", {"rendered": 3, "rejected": {"photometric": 2}})
    hub.stop_workers("gone")
    hub.report_learner({"state": "training", "steps": 7, "target_steps": 20, "loss_mean": 0.25})
    started = hub.started
    hub.coordinator.snapshot()                      # the periodic snapshot; then the hub's process dies
    before = hub.job_stats()
    assert before["rejected"] == 2

    again = JobHub(config, job, run_id="run-1")     # Ray restarts the actor with the same arguments
    stats = again.job_stats()
    assert stats["workers"]["restarts"] == 1 and stats["workers"]["per_worker"]["s#0"]["restarts"] == 1
    assert stats["workers"]["per_worker"]["s#1"]["state"] == "pending"
    assert stats["learner"]["steps"] == 7 and stats["learner"]["loss_mean"] == 0.25
    assert stats["learner"]["state"] == "restored" and "updated" not in stats["learner"]   # not a live report
    assert again.started == started
    assert again.heartbeat("s#0", {"rendered": 4, "rejected": {"photometric": 2}}) is None   # register again
    assert again.register_worker("s#0", "s", {"pid": 12, "node": "n"}) == 1     # the same process rejoins
    assert again.heartbeat("s#0", {"rendered": 5, "rejected": {"photometric": 3}}) is True
    assert again.job_stats()["rejected"] == 3            # only the one new rejection is counted again
    assert again.register_worker("s#0", "s", {"pid": 13, "node": "n"}) == 2     # then a real restart
    assert again.register_worker("s#1", "s", {"pid": 14, "node": "n"}) == 0     # the pending one starts
    again.close()
    hub.close()

    other = JobHub(config, job, run_id="run-2")     # the next `nsf run` of the job: its own counts
    stats = other.job_stats()
    assert stats["workers"]["per_worker"] == {} and stats["learner"]["state"] == "starting"
    assert other.register_worker("s#0", "s", {"pid": 12, "node": "n"}) == 0
    other.close()
