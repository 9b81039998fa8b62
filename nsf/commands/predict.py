"""`nsf predict`: predict disparity for a stereo pair (or folders of pairs)."""
from __future__ import annotations

import sys
from pathlib import Path

from learner.errors import LearnerError
from nsf.inference_options import AUTO, add_backend_argument, add_scale_argument, chosen_scale
from nsf import storage_options
from nsf.modelref import MODEL_HELP, resolve_model
from nsf.ranges import ITERS_MEANING, whole_number
from nsf.sizes import format_size

HELP = "predict disparity for a stereo pair (or folders of pairs)"
SKIPPED_SHOWN = 5  # names listed in the warning about left images without a right one


def add_arguments(parser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--model", metavar="CKPT", help=MODEL_HELP)
    storage_options.add_argument(parser)
    what.add_argument("--method", choices=["sgbm"], help="classical SGBM (left-right check, holes filled)")
    parser.add_argument("left", type=Path, metavar="LEFT", help="left image, or a folder of left images")
    parser.add_argument("right", type=Path, metavar="RIGHT",
                        help="right image, or a folder of right images with the same file names")
    parser.add_argument("--out", type=Path, required=True,
                        help="disparity PFM (pixels, left view); a folder when LEFT/RIGHT are folders")
    parser.add_argument("--vis", type=Path, help="colorized disparity PNG with a colour bar (folder for folders)")
    parser.add_argument("--png16", type=Path, help="16-bit PNG disparity, value = d * --png16-scale (folder for folders)")
    parser.add_argument("--png16-scale", type=float, default=256.0,
                        help="16-bit PNG value per pixel of disparity (default 256, KITTI's format; nsf scene "
                             "render writes 64, the paper's); the PNG itself does not record it")
    parser.add_argument("--ndisp", type=_search_range, default=None,
                        help="--method sgbm's search range in pixels, a multiple of 16 (OpenCV's rule); "
                             "disparities beyond it are lost (default: estimated per pair)")
    parser.add_argument("--iters", type=whole_number(1, ITERS_MEANING), default=None,
                        help="GRU iterations, >= 1 (default: the preset's test iterations)")
    add_scale_argument(parser, "; the disparity written is at the pair's size")
    parser.add_argument("--device", default="auto", help="torch device: auto (cuda if present), cpu, cuda, cuda:1 ...")
    add_backend_argument(parser)


def _search_range(text: str) -> int:
    """argparse type of --ndisp: a positive multiple of SGBM's step (learner.sgbm imported only when given)."""
    from learner.sgbm import NDISP_STEP
    return whole_number(NDISP_STEP, "SGBM's search range in pixels", multiple_of=NDISP_STEP)(text)


def _pairs(args) -> list[tuple[Path, Path, str]]:
    """(left, right, output stem) for one pair or for the matching names of two folders; left
    images with no right image of their name are skipped with one warning line naming them."""
    from learner.datasets import IMAGE_SUFFIXES

    if args.left.is_dir() != args.right.is_dir():
        raise LearnerError(f"{args.left} and {args.right}: give two image files or two folders")
    if not args.left.is_dir():
        return [(args.left, args.right, args.out.stem)]
    lefts = {p.name: p for p in sorted(args.left.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    matched = [(p, args.right / name, Path(name).stem) for name, p in lefts.items()
               if (args.right / name).is_file()]
    if not matched:
        raise LearnerError(f"{args.left} and {args.right}: no image names in common; right images must "
                           "have the same file names as the left ones")
    unmatched = [name for name in lefts if not (args.right / name).is_file()]
    if unmatched:
        shown = ", ".join(unmatched[:SKIPPED_SHOWN]) + (f" and {len(unmatched) - SKIPPED_SHOWN} more"
                                                        if len(unmatched) > SKIPPED_SHOWN else "")
        print(f"warning: skipping {len(unmatched)} of {len(lefts)} left images with no right image of the same "
              f"name in {args.right}: {shown}", file=sys.stderr, flush=True)
    return matched


def _target(option: Path | None, folder_mode: bool, stem: str, suffix: str) -> Path | None:
    if option is None:
        return None
    if folder_mode:
        option.mkdir(parents=True, exist_ok=True)
        return option / f"{stem}{suffix}"
    option.parent.mkdir(parents=True, exist_ok=True)
    return option


def run(args) -> int:
    from nsf.outputs import check_output
    for option in ("out", "vis", "png16"):
        check_output(getattr(args, option), f"--{option}", folder=args.left.is_dir())
    from common.pfm import write_pfm
    from common.progress import Progress
    from learner.datasets import read_image
    from learner.evaluate import make_predictor, predict_resized
    from learner.png16 import write_png16
    from learner.visualize import disparity_picture, save_rgb

    if args.ndisp is not None and args.method is None:
        raise LearnerError(f"--ndisp {args.ndisp}: the search range of --method sgbm; a network (--model) "
                           "searches no fixed range, drop --ndisp")
    if not 0 < args.png16_scale < float("inf"):
        raise LearnerError(f"--png16-scale {args.png16_scale:g}: give a positive value per pixel (256 KITTI, 64 paper)")
    folder_mode = args.left.is_dir()
    pairs = _pairs(args)
    model = resolve_model(args.model, args.workspace, storage_options.options(args)) if args.model is not None else None
    predict, label = make_predictor(model, args.method, args.iters, args.device, args.backend)
    scale = chosen_scale(args.scale, args.method, model)
    for left_path, right_path, stem in Progress(f"predict {label}", len(pairs), "pair",
                                                enabled=len(pairs) > 1).iterate(pairs):
        left, right = read_image(left_path), read_image(right_path)
        if left.shape != right.shape:
            raise LearnerError(f"{left_path} ({format_size(left.shape[:2])}) and {right_path} "
                               f"({format_size(right.shape[:2])}) differ in size; pass a rectified pair")
        disparity, factor = predict_resized(predict, scale, left, right, args.ndisp)
        print(f"predict: {left_path.name} ({format_size(left.shape[:2])}) at input scale {factor:g}"
              f"{' (auto)' if args.scale == AUTO else ''}", flush=True)
        write_pfm(_target(args.out, folder_mode, stem, ".pfm"), disparity)
        if args.vis is not None:
            save_rgb(_target(args.vis, folder_mode, stem, ".png"), disparity_picture(disparity))
        if args.png16 is not None:
            write_png16(_target(args.png16, folder_mode, stem, ".png"), disparity, args.png16_scale)
    where = args.out if folder_mode else args.out.parent
    png16 = "" if args.png16 is None else f"; 16-bit PNGs in {args.png16}, value = d x {args.png16_scale:g}"
    print(f"wrote {len(pairs)} disparity map(s) to {where}{png16}")
    return 0
