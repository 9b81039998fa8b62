"""The socket service: a Writer and a Reader in another process, through CoordinatorClient."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from buffer import BufferConfig, BufferError, Coordinator, CoordinatorClient, CoordinatorServer, Store, Writer
from buffer.check import token_record
from buffer.reader import read_valid

H, W = 16, 24

_CHILD = textwrap.dedent("""
    import json, sys
    from buffer import CoordinatorClient, Reader, Store, Writer
    from buffer.check import token_record
    url, address, key = sys.argv[1:4]
    client = CoordinatorClient(address, bytes.fromhex(key))
    store = Store.open(url)
    slots = [Writer(store, client).write(token_record(t, "remote", store.height, store.width)) for t in (1, 2, 3)]
    reader = Reader(store, client, batch_size=2, prefetch=1)
    batch = reader.next_batch(timeout=10)
    reader.close()
    print(json.dumps({"slots": slots, "tokens": sorted(m["token"] for m in batch["meta"]),
                      "shape": list(batch["left"].shape)}))
""")


def test_writer_and_reader_in_another_process(tmp_path):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(BufferConfig(url=url, capacity=4, height=H, width=W, min_fill=3))
    server = CoordinatorServer(coordinator)
    try:
        out = subprocess.run([sys.executable, "-c", _CHILD, url, server.address, server.authkey.hex()],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        result = json.loads(out.stdout)
        assert result["slots"] == [0, 1, 2] and result["shape"] == [2, H, W, 3]
        assert set(result["tokens"]) <= {1, 2, 3}
        client = CoordinatorClient(server.address, server.authkey)
        stats = client.stats()
        assert stats["inserts"] == 3 and stats["scenes"]["remote"]["count"] == 3 and stats["samples"] >= 2
        with pytest.raises(BufferError, match="batch size must be positive"):  # errors cross as their type
            client.sample(0)
        with pytest.raises(BufferError, match="refused the authkey"):
            CoordinatorClient(server.address, b"wrong key").stats()
        client.close()
    finally:
        server.close()
        coordinator.close()


def test_lease_ahead_writer_commits_and_leases_in_one_call(tmp_path, clock):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(BufferConfig(url=url, capacity=5, height=H, width=W, min_fill=1, lease_seconds=0.6),
                              clock=clock)
    server = CoordinatorServer(coordinator)
    client = CoordinatorClient(server.address, server.authkey)
    try:
        store = Store.open(url)
        writer = Writer(store, client, lease_ahead=True, clock=clock.now)
        assert [writer.write(token_record(t, "a", H, W)) for t in (1, 2)] == [0, 1]
        states = [state for _, state, _, _ in client.index_table()]
        assert states == ["ready", "ready", "writing", "free", "free"]  # the next sample's lease, held
        assert writer.write(token_record(3, "b", H, W)) == 2  # another scene: held lease given back, new one
        clock.advance(0.7)  # past the held lease's deadline: the next write takes a fresh one
        assert writer.write(token_record(4, "b", H, W)) == 3
        writer.close()
        table = client.index_table()
        assert [state for _, state, _, _ in table] == ["ready"] * 4 + ["free"]  # close() gave the held one back
        for slot, _, version, _ in table[:4]:
            got = read_valid(store, slot, version)  # the hashes written with the arrays match them
            assert got is not None and got[1]["token"] == slot + 1
            np.testing.assert_array_equal(got[0]["disparity"], token_record(slot + 1, "x", H, W)["disparity"])
        stats = client.stats()
        assert stats["inserts"] == 4 and stats["writing"] == 0
        slot, version = client.lease("a")
        committed, following, seconds = client.commit_lease(slot, version, {"bytes": 1}, "a")
        assert committed and len(following) == 2 and seconds == 0.6
        # A retried commit (its answer lost, say) is answered True and publishes nothing twice.
        again, following_again, _ = client.commit_lease(slot, version, {"bytes": 1}, "a")
        assert again is True and client.stats()["inserts"] == 5
        assert client.abort(*following) and client.abort(*following_again)
        client.close()
    finally:
        server.close()
        coordinator.close()
    reopened = Coordinator(BufferConfig(url=url, capacity=5, height=H, width=W, min_fill=1))
    # rebuilt from the rows on disk: the four written samples (slot 4 was only committed by the raw call)
    assert [state for _, state, _, _ in reopened.index_table()] == ["ready"] * 4 + ["free"]
    reopened.close()
