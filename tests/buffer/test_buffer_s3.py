"""The buffer on an object store: s3:// against a local S3-compatible server (moto's, on
127.0.0.1 with a free port) through s3fs, with explicit fsspec storage options.

AWS_ENDPOINT_URL points at a closed local port and no credentials are in the environment,
so any client that did not get the storage options fails here instead of finding a store
(conftest.s3)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import s3fs

from buffer import BufferConfig, Coordinator, Reader, Store, Writer
from buffer.check import token_record
from buffer.errors import BufferError
from nsf.cli import main

H, W = 16, 24


def test_store_round_trip_and_reopen(s3):
    root, options = s3
    url = f"{root}/buf"
    config = BufferConfig(url=url, capacity=4, height=H, width=W, min_fill=1, storage_options=options)
    coordinator = Coordinator(config)
    try:
        writer = Writer(coordinator.store, coordinator)
        slots = {writer.write(token_record(token, "room", H, W)): token for token in (11, 12, 13)}
        batch = Reader(coordinator.store, coordinator, batch_size=3, prefetch=0).next_batch(timeout=10)
        for i, meta in enumerate(batch["meta"]):
            expected = token_record(slots[meta["slot"]], "room", H, W)
            assert np.array_equal(batch["left"][i].numpy(), expected["left"])
            assert np.array_equal(batch["disparity"][i].numpy(), expected["disparity"])
    finally:
        coordinator.close()
    reopened = Coordinator(config)  # the index rebuilt from the object store's meta rows
    try:
        assert sorted(slot for slot, state, _, _ in reopened.index_table() if state == "ready") == sorted(slots)
    finally:
        reopened.close()
    with pytest.raises(BufferError, match="already exists"):
        Store.create(url, 4, H, W, storage_options=options)


@pytest.mark.slow  # 20-40 s: most of it two writer processes importing the buffer package (torch)
def test_buffer_check_and_stats_on_s3(s3, capsys):
    root, options = s3
    flags = [arg for key, value in options.items() for arg in ("--storage-option", f"{key}={value}")]
    code = main(["buffer", "check", f"{root}/checks", "--writers", "2", "--seconds", "3", "--json", *flags])
    result = json.loads(capsys.readouterr().out)
    assert code == 0, result
    assert result["reads"] > 0 and result["writes"] > 0
    assert (result["torn"], result["mixed_versions"], result["lost_committed"]) == (0, 0, 0)
    assert not s3fs.S3FileSystem(**options, skip_instance_cache=True).exists(result["url"])  # removed after

    url = f"{root}/stats"
    coordinator = Coordinator(BufferConfig(url=url, capacity=4, height=H, width=W, min_fill=1, storage_options=options))
    Writer(coordinator.store, coordinator).write(token_record(5, "room", H, W))
    coordinator.close()
    assert main(["stats", url, "--json", *flags]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert (stats["ready"], stats["inserts"], stats["scenes"]["room"]["count"]) == (1, 1, 1)


def test_unreachable_endpoint_is_a_buffer_error(s3):
    root, options = s3
    dead = {**options, "endpoint_url": "http://127.0.0.1:9", "config_kwargs": {"retries": {"max_attempts": 1}}}
    with pytest.raises(BufferError, match="check the URL and its storage options"):
        Store.create(f"{root}/none", 4, H, W, storage_options=dead)
