"""The replay buffer: a Zarr store of triplet samples, the coordinator that indexes it, and the
writer / reader that move samples in and out (docs/interfaces.md "Buffer")."""
from buffer.config import BufferConfig
from buffer.coordinator import Coordinator
from buffer.errors import BufferError, RecordRejected
from buffer.reader import Reader
from buffer.service import CoordinatorClient, CoordinatorServer
from buffer.rebuild import offline_stats
from buffer.store import Store
from buffer.writer import Writer

__all__ = ["BufferConfig", "BufferError", "Coordinator", "CoordinatorClient", "CoordinatorServer", "Reader",
           "RecordRejected", "Store", "Writer", "offline_stats"]
