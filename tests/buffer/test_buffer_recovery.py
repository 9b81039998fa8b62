"""Writers in other processes: a SIGKILL mid-write, and writers + reader hammering one store."""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from buffer import BufferConfig, Coordinator, CoordinatorClient, CoordinatorServer, Writer
from buffer.check import run_check, token_record
from buffer.reader import read_valid

H, W = 16, 24

# A writer that leases a slot, clears its meta row, writes one array and then hangs: the test
# kills it there with SIGKILL, mid-write.
_HANGING_WRITER = textwrap.dedent("""
    import sys, time
    from buffer import CoordinatorClient, Store
    from buffer.check import token_record
    url, address, key = sys.argv[1:4]
    client = CoordinatorClient(address, bytes.fromhex(key))
    store = Store.open(url)
    slot, version = client.lease("b")
    store.write_meta(slot, None)
    store.arrays["left"][slot] = token_record(7, "b", store.height, store.width)["left"]
    print("MID", slot, flush=True)
    time.sleep(600)
""")


def test_sigkill_mid_write(tmp_path, clock):
    url = str(tmp_path / "buf")
    config = BufferConfig(url=url, capacity=3, height=H, width=W, min_fill=1, lease_seconds=1.0)
    coordinator = Coordinator(config, clock=clock)
    writer = Writer(coordinator.store, coordinator)
    for token in (1, 2, 3):
        writer.write(token_record(token, "a", H, W))
    committed = {row[0]: row[2] for row in coordinator.index_table()}
    server = CoordinatorServer(coordinator)
    proc = subprocess.Popen([sys.executable, "-c", _HANGING_WRITER, url, server.address, server.authkey.hex()],
                            stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().split()
        assert line[0] == "MID"
        victim = int(line[1])
        assert victim == 0  # the oldest sample was evicted for it
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        client = CoordinatorClient(server.address, server.authkey)  # plain values through msgpack
        assert client.stats()["writing"] == 1 and client.index_table()[victim][1] == "writing"
        client.close()
    finally:
        proc.kill()
        server.close()
    assert coordinator.index_table()[victim][1] == "writing"
    clock.advance(config.lease_seconds + 0.1)
    table = coordinator.index_table()
    assert table[victim][1] == "free" and coordinator.stats()["expired_leases"] == 1
    for slot in (1, 2):  # committed samples survive, valid
        got = read_valid(coordinator.store, slot, committed[slot])
        assert got is not None and got[1]["token"] == slot + 1
    assert read_valid(coordinator.store, victim, committed[victim]) is None  # the half-written slot is not served
    coordinator.close()
    reopened = Coordinator(config)
    assert reopened.index_table() == table  # the rebuilt index is the same
    assert Writer(reopened.store, reopened).write(token_record(9, "a", H, W)) == victim  # the slot is reused
    reopened.close()


@pytest.mark.slow
@pytest.mark.parametrize("where", ["local", "memory"])
def test_writers_and_reader_never_see_torn_samples(where, tmp_path):
    # local: 2 writer processes over the socket service (one SIGKILLed and restarted halfway);
    # memory:// is only visible in this process, so its writers are threads
    location = str(tmp_path) if where == "local" else f"memory://nsf-hammer-{tmp_path.name}"
    result = run_check(location, writers=2, seconds=3.0, height=H, width=W, capacity=16, min_reads=1000)
    assert result["reads"] >= 1000 and result["writes"] > 50
    assert result["torn"] == 0 and result["mixed_versions"] == 0 and result["lost_committed"] == 0
    assert result["uncommitted_invalid"] == 0
    if where == "local":
        assert not any((tmp_path).iterdir())  # the temporary buffer is removed
