#!/usr/bin/env bash
# GPU figures in one prepared run, for a machine with one CUDA GPU; about 6 minutes, and each part
# has its own time limit, so the script ends within 8 minutes even when a part hangs:
#   train-raft-stereo   the raft-stereo preset's training steps/s with AMP, 320x720 (H x W) crops,
#                       batch 2, 22 GRU iterations, one batch in memory and streamed from a buffer
#   infer-PRESET-WxH    tiny (12 iterations) and raft-stereo-realtime (7) inference, ms per pair,
#                       at 640x480 and 1280x736
#   stream-job          configs/job-tiny.yaml on Ray for 180 s of training, learner and NeRF
#                       workers on the GPU: triplets/s and the learner's data-wait fraction
# Each part's JSON line goes to OUT/PART.json (its log beside it; a part that fails or runs out of
# time writes {"failed": true, "rc": ...}); stdout gets one JSON line with all of them.
#
#   benchmarks/gpu.sh [OUT]                                  # OUT defaults to ./gpu-figures
#   NSF_GPU_DEVICE=cpu NSF_GPU_QUICK=1 benchmarks/gpu.sh OUT   # smoke sizes on a CPU: checks the
#                                                            # script, its figures mean nothing
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
OUT=${1:-gpu-figures}
DEVICE=${NSF_GPU_DEVICE:-cuda}
QUICK=${NSF_GPU_QUICK:-0}
mkdir -p "$OUT"

part() {   # part NAME LIMIT_S COMMAND...: the command's last stdout line becomes OUT/NAME.json
    local name=$1 limit=$2 rc
    shift 2
    echo "== $name (at most ${limit} s)" >&2
    timeout --kill-after=10 "$limit" "$@" > "$OUT/$name.out" 2> "$OUT/$name.log"
    rc=$?
    if [ "$rc" -eq 0 ]; then
        tail -n 1 "$OUT/$name.out" > "$OUT/$name.json"
    else
        echo "{\"failed\": true, \"rc\": $rc}" > "$OUT/$name.json"
        echo "   failed (rc $rc): $OUT/$name.log" >&2
    fi
}

if [ "$QUICK" = 1 ]; then
    TRAIN=(--preset tiny --crop 128x64 --steps 1 --blocks 1)
    SIZES=(128x64)
    JOB=(--set runtime.max_seconds=8 --set nerf.fit.steps=20 --set buffer.min_fill=2)
else
    TRAIN=(--preset raft-stereo --crop 720x320 --steps 10 --blocks 2)
    SIZES=(640x480 1280x736)
    JOB=(--set runtime.max_seconds=180 --set runtime.learner_num_gpus=0.5 --set workers.num_gpus=0.25)
fi

part device 60 "$PY" -c "import json, torch; print(json.dumps({'torch': torch.__version__, 'cuda': torch.version.cuda,
    'gpu': torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}))"
part train-raft-stereo 150 "$PY" benchmarks/learner.py "${TRAIN[@]}" --batch 2 --device "$DEVICE" --settings ''
for spec in tiny:12 raft-stereo-realtime:7; do
    preset=${spec%%:*}
    for size in "${SIZES[@]}"; do
        part "infer-$preset-$size" 60 "$PY" benchmarks/learner.py --preset "$preset" --crop 128x64 --batch 1 \
            --steps 1 --blocks 1 --device "$DEVICE" --settings '' --inference-size "$size" --inference-iters "${spec##*:}"
    done
done
part stream-job 300 "$PY" benchmarks/job.py --config configs/job-tiny.yaml --modes ray --cpus 8 --steps 1000000 \
    --set learner.device="$DEVICE" "${JOB[@]}"

"$PY" - "$OUT" <<'EOF'
import json
import sys
from pathlib import Path


def figures(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except ValueError:
        return {"failed": True, "last_line": path.read_text().strip()[:200]}


print(json.dumps({"benchmark": "gpu", **{p.stem: figures(p) for p in sorted(Path(sys.argv[1]).glob("*.json"))}}))
EOF
