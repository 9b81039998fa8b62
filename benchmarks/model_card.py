"""The evaluation table of a model card: `nsf eval` of each model and SGBM on Motorcycle,
Middlebury 2001-2006 (35 pairs) and Teddy-H at one or more input scales.

Each row is one `nsf eval ... --json` command (printed, so the card can list it and a fresh clone
rerun it); the table is markdown on stderr, the figures one JSON line on stdout. Models are
`--model LABEL=REF` (REF anything `nsf eval --model` takes, e.g. ns-tiny or a demo's model.pt);
`--untrained PRESET` adds the untrained network of that preset, built after seeding torch with
`--seed` as the Learner does (written to OUT/untrained-PRESET.pt). Without --model: the shipped
ns-tiny. `--quick`: Motorcycle only (a smoke run).

  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/model_card.py --model ns-tiny=ns-tiny \\
      --model demo=/tmp/nsf-demo/model.pt --untrained tiny --scale 0.5,1 --out /tmp/nsf-card
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Run as a script, this folder comes first on sys.path and its learner.py would shadow the package.
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "stereo"
DATASETS = {
    "motorcycle": "motorcycle",
    "middlebury-2001-2006": f"middlebury-legacy:{DATA / 'middlebury-2001-2006' / 'manifest.json'}",
    "teddy-H": f"middlebury:{DATA / 'middlebury-2014-teddy-H'}",
}
COLUMNS = ("bad1", "bad2", "bad3", "epe")


def evaluate(method: list[str], dataset: str, scale: float, json_path: Path) -> tuple[str, dict]:
    """Run one `nsf eval` -> (its command line, its result JSON)."""
    command = ["nsf", "eval", *method, "--dataset", DATASETS[dataset], "--scale", f"{scale:g}", "--threads", "1",
               "--json", str(json_path)]
    done = subprocess.run([str(Path(sys.executable).parent / "nsf"), *command[1:]], cwd=ROOT,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"model_card: {shlex.join(command)} failed: {done.stderr.strip()[-500:]}")
    return shlex.join(command), json.loads(json_path.read_text())


def cells(result: dict | None) -> list[str]:
    return ["-"] * len(COLUMNS) if result is None else [
        f"{result[c]:.2f}" if c == "epe" else f"{result[c]:.1f}" for c in COLUMNS]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", action="append", default=None, metavar="LABEL=REF",
                        help="a model to evaluate, as LABEL=anything --model takes (repeatable; default "
                             "ns-tiny=ns-tiny)")
    parser.add_argument("--untrained", metavar="PRESET", help="add the untrained network of this preset")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scale", type=lambda text: [float(v) for v in text.split(",")], default=[0.5],
                        help="input scales, comma-separated (default 0.5): one table row per scale")
    parser.add_argument("--out", type=Path, default=None, help="folder for the result JSONs (default: a new "
                                                                      "temporary folder)")
    parser.add_argument("--quick", action="store_true", help="Motorcycle only")
    args = parser.parse_args()
    args.out = args.out or Path(tempfile.mkdtemp(prefix="nsf-card-"))
    args.out.mkdir(parents=True, exist_ok=True)
    methods = {label: ["--model", ref] for label, ref in (m.split("=", 1) for m in args.model or ["ns-tiny=ns-tiny"])}
    if args.untrained:
        from learner.models import save_untrained
        path = save_untrained(args.out / f"untrained-{args.untrained}.pt", args.untrained, args.seed)
        methods["untrained"] = ["--model", str(path)]
    methods["SGBM"] = ["--method", "sgbm"]
    figures, lines = {}, []
    header = ["dataset", "scale", "method", "images"] + [f"{c} all" for c in COLUMNS] + [f"{c} noc" for c in COLUMNS]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for dataset in list(DATASETS)[:1] if args.quick else DATASETS:
        for scale in args.scale:
            for label, method in methods.items():
                command, result = evaluate(method, dataset, scale, args.out / f"{dataset}-{scale:g}-{label}.json")
                print(command, file=sys.stderr, flush=True)
                figures.setdefault(f"{scale:g}", {}).setdefault(dataset, {})[label] = {
                    "command": command, "all": result["all"], "noc": result["noc"], "images": result["n_images"]}
                lines.append("| " + " | ".join([dataset, f"{scale:g}", label, str(result["n_images"])]
                                               + cells(result["all"]) + cells(result["noc"])) + " |")
    print("\n".join(lines), file=sys.stderr)
    print(json.dumps({"scales": args.scale, "results": figures}))


if __name__ == "__main__":
    main()
