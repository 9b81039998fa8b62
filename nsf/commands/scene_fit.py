"""`nsf scene fit`: fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json."""
from __future__ import annotations

HELP = "fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json"


def add_arguments(parser) -> None:
    parser.add_argument("name", help="scene name (WORKSPACE/scenes/NAME)")
    parser.add_argument("--preset", default="cpu", help="NeRF preset tiny|cpu|gpu or a YAML path (default cpu)")
    parser.add_argument("--steps", type=int, default=None, help="override the preset's fit.steps")
    parser.add_argument("--seconds", type=float, default=None,
                        help="stop fitting after this many seconds even before --steps (fit.max_seconds)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a preset key, e.g. --set encoder.kind=hash (repeatable)")
    parser.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")


def run(args) -> int:
    import torch

    from factory.errors import FactoryError
    from factory.nerf import NerfConfig, fit_scene
    from nsf.config import load, resolve_preset

    root = args.workspace / "scenes" / args.name
    if not (root / "scene.json").is_file():
        raise FactoryError(f"scene {args.name!r} not found in {args.workspace / 'scenes'}; add it with `nsf scene add` or `nsf synth`")
    overrides = list(args.overrides) + ([f"fit.steps={args.steps}"] if args.steps is not None else []) \
        + ([f"fit.max_seconds={args.seconds}"] if args.seconds is not None else [])
    config = load(NerfConfig, resolve_preset(args.preset, "nerf"), overrides)
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    report = fit_scene(root, config, progress=True, device=device)
    held = report["heldout_psnr"]
    held_text = f"held-out PSNR {held:.2f} dB on {len(report['heldout_views'])} views" if held is not None else "no held-out views"
    print(f"fit: scene {args.name!r}, preset {config.preset}, {report['steps']} steps in {report['seconds']:.1f} s, "
          f"{held_text} -> {root / 'nerf' / 'model.pt'}")
    return 0
