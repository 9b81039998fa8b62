"""`nsf detach`: remove a scene's workers from a running job.

Each worker stops after its current triplet (a write in progress is committed or aborted, never
left torn); the scene's samples stay in the buffer until eviction replaces them.
"""
from __future__ import annotations

HELP = "remove a scene's workers from a running job"


def add_arguments(parser) -> None:
    from nsf.commands.attach import add_connection_arguments
    parser.add_argument("scene", help="scene name")
    add_connection_arguments(parser)
    parser.add_argument("--timeout", type=float, default=30.0,
                        help="seconds to wait for the workers to stop before killing them (default 30)")


def run(args) -> int:
    from nsf.job.cluster.attach import detach_scene
    ids = detach_scene(args.scene, args.address, args.namespace, args.timeout)
    print(f"nsf detach: stopped {', '.join(ids)}")
    return 0
