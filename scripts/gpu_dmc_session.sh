#!/usr/bin/env bash
# DreamerV3 DMC runs on the GPU machine over several calls of one warm lease
# (scripts/stage_dmc.sh first, here; then carry [".stage/dmc"] on the first call).
#
#   bash scripts/gpu_dmc_session.sh start NAME "bench_dmc.py args"   # detached, in /tmp/dmc/NAME
#   bash scripts/gpu_dmc_session.sh poll SECONDS                        # wait, print, copy to $OUT
#
# `start` installs the staged dm_control the first time on this machine. `poll` sleeps in steps of
# 30 s while any run lives, prints every run's progress and copies each run's summary.json,
# scalars.csv and log tail to $OUT/<NAME>/<run>/ (small files: a call returns 8 at most, so they
# are tarred into one file per poll). A run keeps going only while calls follow each other within
# ~30 s: end each call with a poll and start the next at once.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export PYTHONUNBUFFERED=1 MUJOCO_GL=disable
export PYTHONPATH=/tmp/dmc_site:$PWD/regolith_policy${PYTHONPATH:+:$PYTHONPATH}
mode=${1:?start or poll}
case $mode in
  start)
    name=${2:?name}; args=${3:?bench_dmc args}
    [[ -d /tmp/dmc_site/dm_control ]] || bash .stage/dmc/install.sh
    mkdir -p "/tmp/dmc/$name"
    # shellcheck disable=SC2086
    setsid nohup python benchmarks/bench_dmc.py $args --out "/tmp/dmc/$name" \
      > "/tmp/dmc/$name/suite.log" 2>&1 < /dev/null &
    echo "started $name (pid $!): $args"
    ;;
  poll)
    seconds=${2:?seconds}
    end=$((SECONDS + seconds))
    while (( SECONDS < end )); do
      sleep 30
      pgrep -f benchmarks/bench_dmc.py >/dev/null || { echo "no run alive"; break; }
    done
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader || true
    python - <<'EOF'
import json, pathlib
for summary in sorted(pathlib.Path('/tmp/dmc').glob('*/*/summary.json')):
    try:
        s = json.loads(summary.read_text())
    except ValueError:
        continue
    print(f"{summary.parent.parent.name}/{summary.parent.name}: {s.get('frames')} frames, "
          f"{s.get('episodes')} episodes, last-10 {s.get('last10_mean_return')}, "
          f"{s.get('frames_per_s')} frames/s, official now {s.get('official_now')}")
EOF
    if [[ -n "${OUT:-}" ]]; then
      tar -C /tmp/dmc -czf "$OUT/dmc_runs.tgz" \
        --exclude='*.safetensors' --exclude='*.npz' . 2>/dev/null || true
      ls -la "$OUT"
    fi
    ;;
  *) echo "unknown mode $mode" >&2; exit 2 ;;
esac
