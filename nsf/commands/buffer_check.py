"""`nsf buffer check`: self-test a (shared) store: writer processes and a reader hammer a temporary buffer."""
from __future__ import annotations

import json

from nsf import storage_options

HELP = "self-test a (shared) store: writer processes and a reader hammer a temporary buffer"


def add_arguments(parser) -> None:
    parser.add_argument("location", metavar="PATH_OR_URL",
                        help="where to put the temporary buffer (a directory or fsspec URL); it is removed after")
    parser.add_argument("--writers", type=int, default=2, help="writer processes (default 2)")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to hammer the store (default 10; longer, up to 10x, until a sample was read)")
    parser.add_argument("--json", action="store_true", help="print the counts as one JSON line instead of the verdict")
    storage_options.add_argument(parser)


def verdict_line(result: dict, ok: bool) -> str:
    """'buffer check: PASS|FAIL: ...' with the counts behind the verdict."""
    hint = " (nothing was read: writers too slow? rerun with more --seconds)" if result["reads"] == 0 else ""
    return (f"buffer check: {'PASS' if ok else 'FAIL'}{hint}: {result['reads']} samples read, "
            f"{result['writes']} written; torn {result['torn']}, mixed versions {result['mixed_versions']}, "
            f"lost committed {result['lost_committed']}; expired leases {result['expired_leases']}, "
            f"{result['seconds']:g} s at {result['url']} (removed)")


def run(args) -> int:
    from buffer.check import passed, run_check
    from buffer.errors import BufferError
    if args.writers < 1 or args.seconds <= 0:
        raise BufferError("buffer check needs --writers >= 1 and --seconds > 0")
    result = run_check(args.location, writers=args.writers, seconds=args.seconds,
                       storage_options=storage_options.options(args))
    ok = passed(result)
    print(json.dumps({**result, "passed": ok}) if args.json else verdict_line(result, ok))
    return 0 if ok else 1
