"""`nsf scene list`: list the scenes of the workspace with their image counts and NeRF status.

One row per folder of ``WORKSPACE/scenes`` holding a scene.json: images, image size, SfM
registered/total and reprojection error (imported poses show "-"), and its NeRF
(factory/nerf/lifecycle.py): the preset, steps and held-out PSNR of the finished model
(``nerf/model.pt``, fit.json status "done": nerf "done"), else of an interrupted fit (nerf
"interrupted", steps "done/target"), else nerf "no"; beside a finished model, an interrupted refit
or a finished fit that was not better (the candidate) is named in the nerf cell.
"""
from __future__ import annotations

import json

from nsf.sizes import format_size

HELP = "list the scenes of the workspace with their image counts and NeRF status"

COLUMNS = ("scene", "images", "size", "sfm registered", "reproj px", "preset", "steps", "nerf", "psnr dB")


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object per scene instead of a table")


def _fit(report) -> dict | None:
    """The figures of a fit report (a FitReport) scene list shows, or None."""
    if report is None:
        return None
    psnr = report.heldout_psnr
    return {"status": report.status, "preset": report.preset, "steps": report.steps,
            "target_steps": report.target_steps, "psnr": None if psnr is None else float(psnr)}


def scene_rows(scenes_dir) -> list[dict]:
    """One dict per readable scene under scenes_dir (sorted by name); unreadable ones say why."""
    from factory.errors import FactoryError
    from factory.nerf.lifecycle import finished, interrupted, read_report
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
                     "nerf": _fit(finished(root)), "candidate": _fit(interrupted(root) or read_report(root, "candidate"))})
    return rows


def _cells(row: dict) -> list[str]:
    if "error" in row:
        return [row["scene"], "-", "-", "-", "-", "-", "-", "-", f"unreadable: {row['error']}"]
    sfm = row["sfm"]
    nerf, cand = row["nerf"], row["candidate"]
    if nerf is None and cand is not None and cand["status"] != "done":
        nerf, cand = cand, None                              # only an interrupted fit: show it
    state = "no" if nerf is None else "done" if nerf["status"] == "done" else "interrupted"
    if nerf is not None and cand is not None:
        state += (f"; refit {cand['preset']} interrupted at {cand['steps']}/{cand['target_steps']} (--resume)"
                  if cand["status"] != "done" else
                  f"; a {cand['preset']} fit not better ({_db(cand['psnr'])} dB) in candidate.pt")
    steps = "-" if nerf is None else str(nerf["steps"]) if nerf["status"] == "done" else \
        f"{nerf['steps']}/{nerf['target_steps']}"
    return [row["scene"], str(row["images"]), row["size"],
            f"{sfm['registered']}/{sfm['total']}" if sfm else "-",
            f"{sfm['reprojection_error_px']:.2f}" if sfm else "-",
            "-" if nerf is None else str(nerf["preset"]), steps, state, _db(nerf and nerf["psnr"])]


def _db(psnr: float | None) -> str:
    return "-" if psnr is None else f"{psnr:.2f}"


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
