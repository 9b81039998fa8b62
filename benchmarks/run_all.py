"""Run every benchmark script of benchmarks/ as a subprocess; collect their JSON lines in one file.

Each script prints one JSON line of figures on stdout (its last line that parses as a JSON
object is taken). A script that fails, times out or prints no JSON is recorded with its
exit code and the tail of its stderr, and the run goes on. ``--quick`` passes small budgets:
``--quick`` to scripts whose --help lists it, otherwise the arguments in QUICK_ARGS.

    .venv/bin/python benchmarks/run_all.py [--quick] [--only sfm,nerf] [--out benchmarks/results.json]

Output: {"machine": {...}, "quick": bool, "started": ISO time, "results": {name: {"seconds",
"returncode", "figures": {...} | null, "error": str | null}}}.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ("sfm", "nerf", "buffer", "coordinator", "models", "learner", "eval", "job", "ablation")
QUICK_ARGS = {"buffer": ["--samples", "4", "--repeats", "1"], "models": ["--repeats", "1"],
              "learner": ["--steps", "2", "--blocks", "1"], "job": ["--steps", "5"],
              "threads": ["--seconds", "5", "--repeats", "1"]}
SELF = Path(__file__).stem
SOAKS = {"chaos"}     # runs for minutes with its own Ray instance: by hand only


def scripts(only: list[str] | None) -> list[Path]:
    """Benchmark scripts in ORDER first, then any other benchmarks/*.py (not this one, not the soaks)."""
    found = {p.stem: p for p in HERE.glob("*.py")
             if p.stem != SELF and p.stem not in SOAKS and not p.stem.startswith("_")}
    names = [n for n in ORDER if n in found] + sorted(set(found) - set(ORDER))
    if only:
        missing = sorted(set(only) - set(found))
        if missing:
            raise SystemExit(f"run_all: no benchmark named {', '.join(missing)} (have {', '.join(names)})")
        names = [n for n in names if n in only]
    return [found[n] for n in names]


def quick_args(script: Path) -> list[str]:
    """`--quick` when the script's --help offers it, else QUICK_ARGS[name] (or nothing)."""
    try:
        help_text = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True,
                                   timeout=120).stdout
    except subprocess.TimeoutExpired:
        help_text = ""
    return ["--quick"] if "--quick" in help_text else QUICK_ARGS.get(script.stem, [])


def last_json(stdout: str) -> dict | None:
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                value = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(value, dict):
                return value
    return None


def run_one(script: Path, extra: list[str], timeout: float) -> dict:
    start = time.perf_counter()
    command = [sys.executable, str(script), *extra]
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=HERE.parent)
        code, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as e:
        code, stdout = None, (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        stderr = f"timed out after {timeout:.0f} s"
    figures = last_json(stdout) if code == 0 else None
    error = None
    if figures is None:
        tail = " | ".join(stderr.strip().splitlines()[-3:]) if stderr else ""
        error = f"exit code {code}: {tail}" if code != 0 else "no JSON line on stdout"
    return {"command": " ".join(command[1:]), "seconds": round(time.perf_counter() - start, 1),
            "returncode": code, "figures": figures, "error": error}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small budgets (a smoke run of every benchmark)")
    parser.add_argument("--only", default=None, help="comma-separated benchmark names (default: all)")
    parser.add_argument("--out", type=Path, default=HERE / "results.json")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per benchmark before it is stopped")
    args = parser.parse_args()
    only = [n.strip() for n in args.only.split(",")] if args.only else None
    out = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                       "python": platform.python_version(), "os": platform.platform()},
           "quick": args.quick, "started": datetime.datetime.now().isoformat(timespec="seconds"), "results": {}}
    for script in scripts(only):
        extra = quick_args(script) if args.quick else []
        print(f"run_all: {script.stem} {' '.join(extra)}", file=sys.stderr, flush=True)
        result = run_one(script, extra, args.timeout)
        out["results"][script.stem] = result
        state = "ok" if result["error"] is None else f"FAILED ({result['error']})"
        print(f"run_all: {script.stem}: {state} in {result['seconds']} s", file=sys.stderr, flush=True)
        args.out.write_text(json.dumps(out, indent=1))       # partial results survive an interrupt
    failed = [n for n, r in out["results"].items() if r["error"] is not None]
    print(f"run_all: {len(out['results']) - len(failed)} of {len(out['results'])} benchmarks ok"
          + (f"; failed: {', '.join(failed)}" if failed else "") + f" -> {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
