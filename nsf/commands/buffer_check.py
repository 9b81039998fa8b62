"""`nsf buffer check`: self-test a (shared) store: writer processes and a reader hammer a temporary buffer."""
from __future__ import annotations

import json
import sys

from nsf import storage_options

HELP = "self-test a (shared) store: writer processes and a reader hammer a temporary buffer"


def add_arguments(parser) -> None:
    parser.add_argument("location", metavar="PATH_OR_URL",
                        help="where to put the temporary buffer (a directory or fsspec URL); it is removed after")
    parser.add_argument("--writers", type=int, default=2, help="writer processes (default 2)")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to hammer the store (default 10)")
    storage_options.add_argument(parser)


def run(args) -> int:
    from buffer.check import run_check
    from buffer.errors import BufferError
    if args.writers < 1 or args.seconds <= 0:
        raise BufferError("buffer check needs --writers >= 1 and --seconds > 0")
    result = run_check(args.location, writers=args.writers, seconds=args.seconds,
                       storage_options=storage_options.options(args))
    print(json.dumps(result))
    if result["reads"] == 0:
        print("nsf: error: the check read nothing (writers too slow?); rerun with more --seconds", file=sys.stderr)
        return 1
    return 1 if result["torn"] or result["mixed_versions"] or result["lost_committed"] else 0
