"""`nsf scene list`: list the scenes of the workspace with their image counts and NeRF status.

One row per folder of ``WORKSPACE/scenes`` holding a scene.json: images, image size, SfM
registered/total and reprojection error (imported poses show "-"), whether the NeRF
checkpoint ``nerf/model.pt`` exists and the held-out PSNR recorded in ``fit.json`` (key "heldout_psnr").
"""
from __future__ import annotations

import json

from nsf.sizes import format_size

HELP = "list the scenes of the workspace with their image counts and NeRF status"

COLUMNS = ("scene", "images", "size", "sfm registered", "reproj px", "nerf", "psnr dB")


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object per scene instead of a table")


def _fit_psnr(scene_root) -> float | None:
    path = scene_root / "fit.json"
    try:
        value = json.loads(path.read_text()).get("heldout_psnr")
    except (OSError, ValueError, AttributeError):
        return None
    return float(value) if isinstance(value, (int, float)) else None


def scene_rows(scenes_dir) -> list[dict]:
    """One dict per readable scene under scenes_dir (sorted by name); unreadable ones say why."""
    from factory.errors import FactoryError
    from factory.scene import Scene

    rows = []
    folders = sorted(p for p in scenes_dir.iterdir() if p.is_dir() and not p.name.startswith(".")) \
        if scenes_dir.is_dir() else []
    for root in folders:
        try:
            scene = Scene.load(root)
        except (FactoryError, KeyError, ValueError) as e:
            rows.append({"scene": root.name, "error": str(e).splitlines()[0]})
            continue
        f0 = scene.frames[0] if scene.frames else None
        rows.append({"scene": scene.name, "images": len(scene.frames),
                     "size": format_size((f0.height, f0.width)) if f0 else "-", "sfm": scene.sfm,
                     "nerf": (root / "nerf" / "model.pt").is_file(), "psnr": _fit_psnr(root)})
    return rows


def _cells(row: dict) -> list[str]:
    if "error" in row:
        return [row["scene"], "-", "-", "-", "-", "-", f"unreadable: {row['error']}"]
    sfm = row["sfm"]
    return [row["scene"], str(row["images"]), row["size"],
            f"{sfm['registered']}/{sfm['total']}" if sfm else "-",
            f"{sfm['reprojection_error_px']:.2f}" if sfm else "-",
            "yes" if row["nerf"] else "no",
            f"{row['psnr']:.2f}" if row["psnr"] is not None else "-"]


def run(args) -> int:
    scenes_dir = args.workspace / "scenes"
    rows = scene_rows(scenes_dir)
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    if not rows:
        print(f"no scenes in {scenes_dir}; add one with `nsf scene add SOURCE --name N` or `nsf synth N`")
        return 0
    table = [list(COLUMNS)] + [_cells(r) for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(COLUMNS))]
    for r in table:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    return 0
