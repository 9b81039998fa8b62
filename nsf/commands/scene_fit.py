"""`nsf scene fit`: fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json.

--seconds bounds the whole command (fitting, then the occupancy grid's refresh and the held-out
PSNR in the last fit.finish_share of it). Ctrl-C or SIGTERM stops it with the work kept: the
model of the steps done so far, fit.json marking it interrupted, exit 130.
"""
from __future__ import annotations

import sys

HELP = "fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json"


def space_text(space: dict) -> str:
    """fit.json's space record in words: "NDC space", or "contracted|bounded space, bound B"."""
    if space["contraction"] == "ndc":
        return "NDC space"
    return f"{'contracted' if space['contraction'] else 'bounded'} space, bound {space['bound']:g}"


def add_arguments(parser) -> None:
    parser.add_argument("name", help="scene name (WORKSPACE/scenes/NAME)")
    parser.add_argument("--preset", default="cpu", help="NeRF preset tiny|cpu|gpu or a YAML path (default cpu)")
    parser.add_argument("--steps", type=int, default=None, help="override the preset's fit.steps")
    parser.add_argument("--seconds", type=float, default=None,
                        help="wall-clock budget of the whole command, even before --steps: fitting, then the "
                             "held-out PSNR (a random sample of its pixels if all do not fit) in the last "
                             "fit.finish_share of it (fit.max_seconds; 0: none)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a preset key, e.g. --set encoder.kind=hash (repeatable)")
    parser.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")


def run(args) -> int:
    from common.device import resolve_device
    from factory.errors import FactoryError
    from factory.nerf import NerfConfig, fit_scene
    from factory.nerf.heldout import describe
    from nsf.config import load, resolve_preset
    from nsf.job.common import stop_on_signals

    overrides = list(args.overrides) \
        + ([(f"--steps {args.steps}", f"fit.steps={args.steps}")] if args.steps is not None else []) \
        + ([(f"--seconds {args.seconds:g}", f"fit.max_seconds={args.seconds}")] if args.seconds is not None else [])
    config = load(NerfConfig, resolve_preset(args.preset, "nerf"), overrides)
    root = args.workspace / "scenes" / args.name
    if not (root / "scene.json").is_file():
        raise FactoryError(f"scene {args.name!r} not found in {args.workspace / 'scenes'}; add it with `nsf scene add` or `nsf synth`")
    device = resolve_device(args.device)
    with stop_on_signals() as stop:
        report = fit_scene(root, config, progress=True, device=device, stop=stop, started=args._started)
    checkpoint = root / "nerf" / "model.pt"
    if report["status"] == "interrupted":
        done = (f"wrote the model of those steps to {checkpoint} (fit.json: status interrupted)" if report["steps"]
                else "nothing written")
        print(f"nsf scene fit: interrupted during {report['interrupted_during']} after {report['steps']} of "
              f"{report['target_steps']} steps; {done}", file=sys.stderr)
        return 130
    held = report["heldout"]
    # with fit.exposure the field renders the training images' average exposure, not a held-out photo's
    matched = (f" ({held['psnr_exposure_matched']:.2f} dB with each photo's exposure matched)"
               if held and report["exposure"] and held["psnr"] is not None else "")
    held_text = ("no held-out views" if held is None else f"held-out PSNR {held['psnr']:.2f} dB{matched} {describe(held)}"
                 if held["psnr"] is not None else f"no held-out PSNR {describe(held)}")
    budget = f", budget {report['budget']['max_seconds']:g} s" if report["budget"] else ""
    space = report["space"]
    print(f"fit: scene {args.name!r}, preset {config.preset}, {space['kind']} capture "
          f"({space_text(space)}, "
          f"{space['background']} background), {report['steps']} steps in {report['seconds']:.1f} s "
          f"({report['wall_seconds']:.1f} s in all{budget}), {held_text} -> {checkpoint}")
    return 0
