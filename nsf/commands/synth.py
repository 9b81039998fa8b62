"""`nsf synth`: make a procedural scene with exact poses and depth (tests, demo)."""
from __future__ import annotations

from nsf.sizes import format_size, parse_size

HELP = "make a procedural scene with exact poses and depth (tests, demo)"


def add_arguments(parser) -> None:
    from factory.scenes.synth import LAYOUTS
    parser.add_argument("name", help="scene name (folder WORKSPACE/scenes/NAME)")
    parser.add_argument("--layout", choices=LAYOUTS, default="room",
                        help="room: arc around objects; objects: 360 degree orbit; forward: LLFF-like (default room)")
    parser.add_argument("--views", type=int, default=None, help="number of views (default 12; 24 for objects)")
    parser.add_argument("--size", dest="size_hw", type=parse_size, metavar="WIDTHxHEIGHT", default=(240, 320),
                        help="image size WIDTHxHEIGHT in pixels (default 320x240)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same scene)")
    parser.add_argument("--supersample", type=int, default=2, help="rays per pixel side for anti-aliasing (default 2)")
    parser.add_argument("--texture-size", type=int, default=512,
                        help="finest texture resolution, a power of two 8..512 (smaller: smoother surfaces)")
    parser.add_argument("--force", action="store_true", help="replace an existing scene of that name")


def run(args) -> int:
    from factory.scenes.synth import make_scene
    height, width = args.size_hw
    root = args.workspace / "scenes" / args.name
    scene = make_scene(root, args.name, layout=args.layout, n_views=args.views, width=width,
                       height=height, seed=args.seed, supersample=args.supersample,
                       texture_size=args.texture_size,
                       force=args.force, progress=True)
    print(f"synth: scene {scene.name!r} ({args.layout}, {len(scene.frames)} views {format_size(args.size_hw)}, "
          f"near {scene.near:.3f}, far {scene.far:.3f}) -> {root}")
    return 0
