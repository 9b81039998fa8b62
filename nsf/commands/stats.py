"""`nsf stats`: replay-buffer statistics, live from a job or from a store on disk."""
from __future__ import annotations

import json
from pathlib import Path

from nsf import storage_options

HELP = "replay-buffer statistics, live from a job or from a store on disk"


def add_arguments(parser) -> None:
    parser.add_argument("path", nargs="?", help="buffer store: a directory, an fsspec URL (memory://, s3://...) or "
                                                "a name under WORKSPACE/buffers/ (as train --buffer); omit it for "
                                                "the running job (--address)")
    parser.add_argument("--json", action="store_true", help="print the stats dict as one JSON line")
    storage_options.add_argument(parser)
    parser.add_argument("--plot", type=Path, metavar="PNG",
                        help="also draw per-scene disparity distributions and the fill/rate history")
    from nsf import stats_live
    stats_live.add_arguments(parser)


def _load(args) -> dict:
    """The stats dict to show: from the store on disk (no running job needed)."""
    from buffer import Store, offline_stats
    from nsf.bufferref import resolve_buffer
    path = resolve_buffer(args.path, args.workspace)
    return offline_stats(Store.open(path, read_only=True, storage_options=storage_options.options(args) or None))


def run(args) -> int:
    from nsf import stats_live, stats_view
    from nsf.outputs import check_output
    check_output(args.plot, "--plot")
    if stats_live.wanted(args):
        return stats_live.run(args, _load)
    stats = _load(args)
    if args.json:
        print(json.dumps(stats))
    else:
        stats_view.print_tables(stats)
    if args.plot:
        stats_view.plot(stats, args.plot)
        if not args.json:
            print(f"plot written to {args.plot}")
    return 0
