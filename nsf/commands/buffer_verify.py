"""`nsf buffer verify`: read every row and chunk of an existing buffer; PASS, or FAIL with the damaged slots."""
from __future__ import annotations

import json

from nsf import storage_options

HELP = "read every meta row and chunk of an existing buffer and say whether all of it is whole"


def add_arguments(parser) -> None:
    parser.add_argument("path", metavar="PATH_OR_URL", help="the buffer: a directory or an fsspec URL")
    parser.add_argument("--repair", action="store_true",
                        help="quarantine the damaged slots: clear their meta rows so writers reuse them (their "
                             "sample chunks and every whole slot are kept); run it while no job writes")
    parser.add_argument("--json", action="store_true", help="print the counts as one JSON line instead of the verdict")
    storage_options.add_argument(parser)


def verdict_line(url: str, result: dict) -> str:
    """'buffer verify: PASS|FAIL: N slots: 8 ok, 2 empty, ...; ...' with the counts per problem."""
    counts, damaged = result["counts"], result["damaged"]
    listed = ", ".join(f"{name} {n}" for name, n in counts.items())
    line = f"buffer verify: {'FAIL' if damaged else 'PASS'}: {url}: {result['slots']} slots: {listed}"
    if damaged:
        slots = sorted(damaged)
        line += f"; damaged slots {', '.join(map(str, slots[:10]))}{' ...' if len(slots) > 10 else ''}"
        line += (f"; repaired {result['repaired']} (their meta rows cleared, free for writers)" if result["repaired"]
                 else f"; `nsf buffer verify {url} --repair` frees them")
    return line


def run(args) -> int:
    from buffer import Store
    from buffer.verify import verify
    store = Store.open(args.path, read_only=not args.repair, storage_options=storage_options.options(args) or None)
    result = verify(store, repair=args.repair)
    print(json.dumps({**result, "passed": not result["damaged"]}) if args.json else verdict_line(args.path, result))
    return 1 if result["damaged"] else 0
