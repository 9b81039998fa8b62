"""Live statistics of a running job: `nsf stats --address ADDR [--json | --watch]`, and
`nsf stats PATH --watch` (the store on disk, re-read every interval). Where stdout is not a
terminal (a log file, a pipe) --watch prints one plain, flushed snapshot line per interval
instead of the live tables, which rich would only draw when the watch ends.

The dict is JobHub.job_stats(): the buffer's stats() plus "workers" (alive, pending, restarts,
failed, per_worker (a pending worker with "waiting": what it waits for), per_scene) and "learner"
(steps, loss, steps/s, data-wait fraction, checkpoint).
"""
from __future__ import annotations

import json
import sys
import time

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from common.progress import is_terminal
from nsf import stats_view


def workers_table(stats: dict) -> Table:
    table = Table(title="workers")
    for column in ("worker", "state", "alive", "restarts", "rendered", "s/triplet", "node", "error / waits for"):
        table.add_column(column, justify="right" if column in ("alive", "restarts", "rendered", "s/triplet") else "left")
    for worker_id, w in sorted(stats["workers"]["per_worker"].items()):
        spt = w.get("seconds_per_triplet")
        table.add_row(worker_id, w["state"], "yes" if w["alive"] else "no", str(w["restarts"]),
                      str(w.get("rendered", 0)), f"{spt:.2f}" if spt else "-", str(w.get("ip") or w.get("node", "")),
                      w.get("error") or w.get("waiting") or "")
    return table


def learner_table(stats: dict) -> Table:
    figures = stats.get("learner") or {}
    table = Table(title="learner", show_header=False)
    table.add_column("figure", style="bold")
    table.add_column("value")

    def fmt(value, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    rows = [("state", figures.get("state", "-")),
            ("steps", f"{figures.get('steps', 0)} / {figures.get('target_steps', '?')}"),
            ("loss (recent mean / first steps)", f"{fmt(figures.get('loss_mean'), '.4f')} / {fmt(figures.get('loss_first_mean'), '.4f')}"),
            ("steps per second", fmt(figures.get("steps_per_s"), ".2f")),
            ("data-wait fraction", fmt(figures.get("data_wait_fraction"), ".1%")),
            ("verified / torn samples", f"{figures.get('verified_samples', 0)} / {figures.get('torn_samples', 0)}"),
            ("checkpoint", str(figures.get("checkpoint") or "-"))]
    for name, value in rows:
        table.add_row(name, value)
    return table


def view(stats: dict) -> Group:
    """Every table of a stats dict; the job tables only when it comes from a running job."""
    parts = [stats_view.overview_table(stats), stats_view.scenes_table(stats)]
    parts += [table for table in [stats_view.rejections_table(stats)] if table is not None]
    if "workers" in stats:
        parts += [workers_table(stats), learner_table(stats)]
    return Group(*parts)


def snapshot_line(stats: dict) -> str:
    """One plain line of a stats dict, stamped with the local time: the job's progress line
    (learner | buffer | workers) when it comes from a running job, else the buffer's."""
    from nsf.job.progress import buffer_line, status_line
    return f"{time.strftime('%H:%M:%S')} " + (status_line(stats) if "workers" in stats else buffer_line(stats))


def add_arguments(parser) -> None:
    """The live flags of `nsf stats`."""
    parser.add_argument("--address", help="Ray address of a running job (default without PATH: $RAY_ADDRESS, "
                                          "else the cluster on this machine)")
    parser.add_argument("--namespace", default="nsf", help="Ray namespace of the job (default nsf)")
    parser.add_argument("--watch", action="store_true", help="a live view, refreshed every --interval seconds "
                                                             "(with --json: one JSON line per interval; "
                                                             "to a file or pipe: one plain line per interval)")
    parser.add_argument("--interval", type=float, default=2.0, help="seconds between refreshes (default 2)")


def wanted(args) -> bool:
    """True when `nsf stats` should show the running job or a watch view (not one offline snapshot)."""
    return bool(args.watch or args.address or args.path is None)


def run(args, load_offline) -> int:
    """The live half of `nsf stats`: one snapshot (--json or tables) or a --watch view, from
the running job (--address, or no PATH: $RAY_ADDRESS / the cluster on this machine) or from
the store at PATH."""
    def fetch() -> dict:
        if args.path is not None and args.address is None:
            return load_offline(args)
        from nsf.job.cluster.attach import live_stats
        return live_stats(args.address, args.namespace)

    if not args.watch:
        stats = fetch()
        if args.json:
            print(json.dumps(stats))
        else:
            Console().print(view(stats))
        if args.plot:
            stats_view.plot(stats, args.plot)
        return 0
    try:
        if args.json or not is_terminal(sys.stdout):  # one JSON or plain line per interval
            while True:
                stats = fetch()
                print(json.dumps(stats) if args.json else snapshot_line(stats), flush=True)
                time.sleep(args.interval)
        with Live(view(fetch()), console=Console(), refresh_per_second=4) as live:
            while True:
                time.sleep(args.interval)
                live.update(view(fetch()))
    except KeyboardInterrupt:
        pass
    return 0
