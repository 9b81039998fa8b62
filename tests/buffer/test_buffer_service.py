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


def test_a_served_writer_commits_and_a_retried_commit_publishes_nothing_twice(tmp_path):
    url = str(tmp_path / "buf")
    coordinator = Coordinator(BufferConfig(url=url, capacity=5, height=H, width=W, min_fill=1))
    server = CoordinatorServer(coordinator)
    client = CoordinatorClient(server.address, server.authkey)
    try:
        store = Store.open(url)
        writer = Writer(store, client)
        assert [writer.write(token_record(t, "a", H, W)) for t in (1, 2, 3, 4)] == [0, 1, 2, 3]
        table = client.index_table()
        assert [state for _, state, _, _ in table] == ["ready"] * 4 + ["free"]   # no lease left held
        for slot, _, version, _ in table[:4]:
            got = read_valid(store, slot, version)  # the hashes written with the arrays match them
            assert got is not None and got[1]["token"] == slot + 1
            np.testing.assert_array_equal(got[0]["disparity"], token_record(slot + 1, "x", H, W)["disparity"])
        slot, version = client.lease("a")
        assert client.commit(slot, version, {"bytes": 1})
        # A retried commit (its answer lost, say) is answered True and publishes nothing twice.
        assert client.commit(slot, version, {"bytes": 1}) is True and client.stats()["inserts"] == 5
        client.close()
    finally:
        server.close()
        coordinator.close()
    reopened = Coordinator(BufferConfig(url=url, capacity=5, height=H, width=W, min_fill=1))
    # rebuilt from the rows on disk: the four written samples (slot 4 was only committed by the raw call)
    assert [state for _, state, _, _ in reopened.index_table()] == ["ready"] * 4 + ["free"]
    reopened.close()
