"""The socket service: a Writer and a Reader in another process, through CoordinatorClient."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from buffer import BufferConfig, BufferError, Coordinator, CoordinatorClient, CoordinatorServer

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
