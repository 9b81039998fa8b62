"""`nsf scene fit`: fit the scene's NeRF; prints PSNR as it goes, writes a checkpoint and fit.json.

--seconds bounds the whole command (fitting, then the occupancy grid's refresh and the held-out
PSNR in the last fit.finish_share of it). The fit is a candidate (nerf/candidate.pt) that
replaces the finished model (nerf/model.pt, fit.json) only when there is none, when its held-out
PSNR is higher, or with --force; the last line says which (factory/nerf/lifecycle.py). Ctrl-C or
SIGTERM stops it with the work kept: the model of the steps done so far in the candidate, marked
interrupted, the finished model untouched, exit 130; --resume continues it (its own settings,
within this command's --seconds).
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
    parser.add_argument("--preset", default=None, help="NeRF preset tiny|cpu|gpu or a YAML path (default cpu)")
    parser.add_argument("--steps", type=int, default=None, help="override the preset's fit.steps")
    parser.add_argument("--seconds", type=float, default=None,
                        help="wall-clock budget of the whole command, even before --steps: fitting, then the "
                             "held-out PSNR (a random sample of its pixels if all do not fit) in the last "
                             "fit.finish_share of it (fit.max_seconds; 0: none)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a preset key, e.g. --set encoder.kind=hash (repeatable)")
    parser.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")
    parser.add_argument("--resume", action="store_true",
                        help="continue the scene's interrupted fit with its own preset, steps and settings, within "
                             "--seconds (counted afresh)")
    parser.add_argument("--force", action="store_true",
                        help="let this fit replace the finished model even when its held-out PSNR is not higher "
                             "(the replaced one is kept as nerf/previous.pt)")


def outcome_text(report, root) -> str:
    """What a finished fit (its FitReport) did to the finished model, in words, ending with where it is."""
    from factory.nerf.lifecycle import model_paths
    old, outcome = report.compared_with, report.outcome
    if outcome == "first":
        return f"the scene's first NeRF -> {model_paths(root, 'model')[0]}"
    if outcome == "kept":
        why = ("no held-out PSNR on both to compare" if old.heldout_psnr is None or report.heldout_psnr is None
               else "they held out different views, so their PSNRs do not compare"
               if old.heldout_views != report.heldout_views else "this fit is not better")
        return (f"kept the finished model ({old}): {why}; this fit -> {model_paths(root, 'candidate')[0]} "
                f"(--force replaces)")
    reason = "as --force asks" if outcome == "forced" else "better held-out PSNR"
    return (f"replaced the finished model ({old}; {reason}), kept as {model_paths(root, 'previous')[0]} "
            f"-> {model_paths(root, 'model')[0]}")


def run(args) -> int:
    from common.device import resolve_device
    from factory.errors import FactoryError
    from factory.nerf import NerfConfig, fit_scene, resume_fit
    from factory.nerf.heldout import describe
    from factory.nerf.lifecycle import interrupted, model_paths
    from nsf.config import load, resolve_preset
    from nsf.job.stopping import stop_on_signals

    root = args.workspace / "scenes" / args.name
    if args.resume:
        given = [flag for flag, value in (("--preset", args.preset), ("--steps", args.steps),
                                          ("--set", args.overrides or None)) if value is not None]
        if given:
            raise FactoryError(f"--resume continues the interrupted fit with its own settings; drop {', '.join(given)} "
                               f"(or fit afresh without --resume)")
        if args.seconds is not None and args.seconds < 0:
            raise FactoryError(f"--seconds {args.seconds:g}: must be >= 0 (0: no budget)")
    else:
        overrides = list(args.overrides) \
            + ([(f"--steps {args.steps}", f"fit.steps={args.steps}")] if args.steps is not None else []) \
            + ([(f"--seconds {args.seconds:g}", f"fit.max_seconds={args.seconds}")] if args.seconds is not None else [])
        config = load(NerfConfig, resolve_preset(args.preset or "cpu", "nerf", "--preset"), overrides)
    if not (root / "scene.json").is_file():
        raise FactoryError(f"scene {args.name!r} not found in {args.workspace / 'scenes'}; add it with `nsf scene add` or `nsf synth`")
    device = resolve_device(args.device)
    waiting = interrupted(root)
    if waiting and not args.resume:
        print(f"nsf scene fit: starting afresh; the interrupted fit ({waiting.summary()}) is replaced "
              f"(--resume continues it instead)", file=sys.stderr)
    with stop_on_signals() as stop:
        kwargs = {"progress": True, "device": device, "stop": stop, "started": args._started, "force": args.force}
        report = (resume_fit(root, args.seconds or 0.0, **kwargs) if args.resume else fit_scene(root, config, **kwargs))
    if report is None:
        print("nsf scene fit: interrupted before its first step; nothing new written", file=sys.stderr)
        return 130
    if report.interrupted_during == "budget":
        print(f"nsf scene fit: the time budget ended the fit at step {report.steps}, before fit.min_steps "
              f"{report.config['fit']['min_steps']}; kept them (not used to render); "
              f"continue with `nsf scene fit {args.name} --resume --seconds S`", file=sys.stderr)
        return 1
    if report.status == "interrupted":
        print(f"nsf scene fit: interrupted during {report.interrupted_during} after {report.steps} of "
              f"{report.target_steps} steps; kept them in {model_paths(root, 'candidate')[0]} (the finished model "
              f"untouched); continue with `nsf scene fit {args.name} --resume`", file=sys.stderr)
        return 130
    held = report.heldout
    # with fit.exposure the field renders the training images' average exposure, not a held-out photo's
    matched = (f" ({held['psnr_exposure_matched']:.2f} dB with each photo's exposure matched)"
               if held and report.exposure and held["psnr"] is not None else "")
    held_text = ("no held-out views" if held is None else f"held-out PSNR {held['psnr']:.2f} dB{matched} {describe(held)}"
                 if held["psnr"] is not None else f"no held-out PSNR {describe(held)}")
    budget = f", budget {report.budget['max_seconds']:g} s" if report.budget else ""
    space = report.space
    resumed = f", resumed at step {report.resumed_at[-1]}" if report.resumed_at else ""
    print(f"fit: scene {args.name!r}, preset {report.preset}, {space['kind']} capture "
          f"({space_text(space)}, "
          f"{space['background']} background), {report.steps} steps in {report.seconds:.1f} s "
          f"({report.wall_seconds:.1f} s in all{budget}{resumed}), {held_text}; {outcome_text(report, root)}")
    return 0
