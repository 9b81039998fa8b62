"""CPU threads of the compute verbs: ``--threads N`` on `nsf run`, `train`, `eval`, ...

torch (and OpenCV) start one thread per core of the machine, however many of those cores the
process may use or other jobs keep busy; on cores that other jobs keep busy, extra threads make
a local job's learner step several times slower than one (benchmarks/README.md, "Threads"). The verbs
therefore set the thread count themselves: ``--threads N``, else ``$OMP_NUM_THREADS`` when set
(the user's standing choice), else the cores this process may run on (its affinity mask) that
other work is not keeping busy as the verb starts (the 1-minute load average), at least one.

In local mode the learner and the scene renderers take turns on the one thread of the loop,
so each uses all N in its turn. On Ray every actor is its own process and sets its threads
from the CPUs it reserved (`actor_threads`).
"""
from __future__ import annotations

import argparse
import os


def available_cores() -> int:
    """CPU cores this process may run on: its affinity mask (cpu_count where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity masks on this platform (macOS)
        return os.cpu_count() or 1


def idle_cores() -> int:
    """`available_cores()` less the cores the 1-minute load average says are busy (rounded), at
    least one: a busy core would deschedule one of torch's threads, and every parallel region
    then waits for it."""
    try:
        busy = round(os.getloadavg()[0])
    except OSError:  # no load average on this platform
        busy = 0
    return max(1, available_cores() - busy)


def default_threads() -> int:
    """Threads a verb uses without --threads: $OMP_NUM_THREADS when it is a positive integer,
    else `idle_cores()`."""
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(env) if env.isdigit() and int(env) > 0 else idle_cores()


def actor_threads(num_cpus: float) -> int:
    """Threads of a Ray actor that reserved `num_cpus` CPUs: its whole CPUs, at least one."""
    return max(1, int(num_cpus))


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number of threads >= 1")
    return n


def add_threads_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--threads", type=_positive, default=None, metavar="N",
                        help="CPU threads for torch and OpenCV in this process (default: $OMP_NUM_THREADS "
                             f"if set, else the cores this process may use that the load average says are "
                             f"idle: {idle_cores()} of {available_cores()} here now)")


def apply_threads(threads: int | None) -> int:
    """Set torch's and OpenCV's thread counts to `threads` (None: `default_threads()`) -> it."""
    import cv2
    import torch
    n = threads or default_threads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    return n
