"""`nsf attach`: add a scene worker to a running job.

``nsf attach N [--address ADDR] [--workers K] [--resources NAME=AMOUNT ...]``: N is a scene of the
workspace, ``synth:NAME[:LAYOUT]`` or ``NAME=CAPTURE_PATH`` (made, added and fitted first, with
the running job's settings, when needed). Its triplets enter the job's buffer; scene-balanced
eviction makes room for them until the scene holds its share. It waits up to --wait seconds until
Ray has placed and started the workers; one still pending is named with what it waits for (e.g.
"needs 0.5 CPU, 0 free on the cluster"), stays queued in Ray, and the exit status is 1.
"""
from __future__ import annotations

HELP = "add a scene worker to a running job"


def resources_arg(text: str) -> tuple[str, float]:
    import argparse
    name, _, amount = text.partition("=")
    try:
        return name, float(amount or 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=AMOUNT, e.g. render_node=1") from None


def add_connection_arguments(parser) -> None:
    """--address and --namespace, shared by the verbs that talk to a running job."""
    parser.add_argument("--address", help="Ray cluster address (default: $RAY_ADDRESS, else the cluster "
                                          "started on this machine)")
    parser.add_argument("--namespace", default="nsf", help="Ray namespace of the job (default nsf)")


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene name in the workspace, synth:NAME[:LAYOUT] or NAME=CAPTURE_PATH")
    add_connection_arguments(parser)
    parser.add_argument("--workers", type=int, default=1, metavar="K", help="number of workers to add (default 1)")
    parser.add_argument("--resources", type=resources_arg, action="append", metavar="NAME=AMOUNT",
                        help="custom Ray resources of the new workers (replaces the job's workers.resources), "
                             "e.g. --resources render_node=1 to place them on the nodes that have it")
    parser.add_argument("--wait", type=float, default=30.0, metavar="SECONDS",
                        help="how long to wait for Ray to start the workers (default 30); a worker still "
                             "pending then is reported with what it waits for (exit 1)")


def run(args) -> int:
    from nsf.errors import JobError
    from nsf.job.cluster.attach import attach_scene
    if args.workers < 1:
        raise JobError(f"--workers {args.workers}: must be at least 1")
    resources = dict(args.resources) if args.resources else None
    ids, pending = attach_scene(args.scene, args.workspace, args.address, args.namespace, args.workers, resources,
                                args.wait)
    started = [i for i in ids if i not in pending]
    if started:
        print(f"nsf attach: started {', '.join(started)} in the job of namespace {args.namespace!r}")
    for worker_id, why in pending.items():
        print(f"nsf attach: {worker_id} pending after {args.wait:g} s: {why}; Ray keeps it queued "
              f"(`nsf detach {worker_id.rsplit('#', 1)[0]}` withdraws the scene's workers)")
    return 1 if pending else 0
