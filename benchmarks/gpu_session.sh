#!/usr/bin/env bash
# The GPU figures that issues #4 and #8 still need, in one command on the GPU machine, the most
# wanted first. Each part writes its JSON under $OUT when it ends and the log says when each part
# began, so a call stopped at its limit (or at the session's last device second) keeps what is done.
#
#   here:   scripts/stage_device.sh             (STAGE_OLD=<commit> also stages that commit's solver)
#   there:  call 1 and 2 of stage_device.sh's header, call 2 ending in:  bash benchmarks/gpu_session.sh
#
# Parts: (1) granular, 16 envs x 100k, settled and collapse scenes, one-step adaptive lists, quiet
# particles skipped with resting lists kept and not (keep_resting_lists), and neither (skip_quiet off),
# at the solver's default 4 substeps x 4 iterations, then GPU time per kernel of the settled scene; (2) the granular tests on CUDA; (3) both scenes
# on the staged old solver (.stage/old), for an A/B on one card, at OLD_ARGS (default 4 x 2, what
# e4a473f's benchmark takes: its lists serve one step each, it has no --neighbor-steps); (4) this solver at 4 x 2 (part 3's setting) and at 2 x 4 and
# 2 x 2 (the cheaper settings of README's table), skip_quiet on and off; (5) with DREAMER=1, DreamerV3 training throughput
# (paper_proprio, train ratio 256, compiled).
# PARTS="new profile tests old settings dreamer" (any of them; default all) runs only those, for a
# session with little device time left.
# Exits 1 if any part failed (each part's failure is also in the log).
# For a dry run on a CPU: DEVICE=cpu ENVS=2 PARTICLES=2000 STEPS=10 SITE=<site-packages> OUT=/tmp/o
set -uo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
OUT=${OUT:?set OUT (the device tool sets it)}
DEVICE=${DEVICE:-cuda:0}; ENVS=${ENVS:-16}; PARTICLES=${PARTICLES:-100000}; STEPS=${STEPS:-300}
SITE=${SITE:-/tmp/site}
export MUJOCO_GL=disable REGOLITH_CACHE=/tmp/regolith_cache PYTHONUNBUFFERED=1
if [[ $DEVICE == cuda* ]]; then
  export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$ROOT/.stage/kernels}   # the staged sm_90 kernels
fi
# the cmeel prefix's packages (Pinocchio), where STAGE_EXCAVATION staged them
new_path=$SITE:$SITE/cmeel.prefix/lib/python3.12/site-packages:$ROOT/regolith_sim:$ROOT/regolith_osc_controller
new_path=$new_path:$ROOT/regolith_policy:$ROOT/tests
start=$(date +%s)
failed=()
want() { [[ " ${PARTS:-all} " == *" all "* || " ${PARTS:-all} " == *" $1 "* ]]; }
part() { echo "== $1, at $(( $(date +%s) - start )) s"; }
check() { local rc=$?; [[ $rc == 0 ]] || { failed+=("$1 (exit $rc)"); echo "== FAILED: $1 (exit $rc)"; }; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader 2>/dev/null
B="--device $DEVICE --envs $ENVS --particles $PARTICLES --steps $STEPS --lists adaptive"

if want new; then
part "granular, this solver"
# the default (quiet skipped, resting lists kept), without kept lists, then without either (as before d0d7ebb)
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --scene settled collapse --neighbor-steps 1 \
  --skip-quiet on --keep-lists on off --out "$OUT/granular_new.json"; check "granular, this solver"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --scene settled collapse --neighbor-steps 1 \
  --skip-quiet off --keep-lists off --out "$OUT/granular_new_all_solved.json"; check "granular, all solved"
fi
if [[ $DEVICE == cuda* ]] && want profile; then
  part "granular, GPU time per kernel, settled scene, quiet particles skipped, resting lists kept and not (a second round of part 1)"
  PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --scene settled --neighbor-steps 1 --skip-quiet on \
    --keep-lists on off --profile --out "$OUT/granular_profile.json"; check "granular profile"
fi
if want tests; then
part "granular tests"
PYTHONPATH=$new_path python -m pytest -q -p no:cacheprovider tests/test_granular.py 2>&1 | tail -15
check "granular tests"
fi
if [[ -d .stage/old ]] && want old; then
  part "granular, the staged old solver ($(cat .stage/old/COMMIT 2>/dev/null))"
  # its benchmark puts its own regolith_sim first on the path
  PYTHONPATH=$SITE python .stage/old/benchmarks/bench_granular.py $B ${OLD_ARGS:---substeps 4 --iterations 2} \
    --scene collapse settled --out "$OUT/granular_old.json"; check "granular, old solver"
fi
if want settings; then
part "granular, this solver, 4 x 2, 2 x 4 and 2 x 2"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 4 --iterations 2 --scene settled collapse \
  --neighbor-steps 1 --skip-quiet on off --keep-lists on off --out "$OUT/granular_new_4x2.json"; check "granular, 4 x 2"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 2 --iterations 4 2 --scene settled collapse \
  --neighbor-steps 1 --skip-quiet on off --keep-lists on off --out "$OUT/granular_new_2_substeps.json"; check "granular, 2 substeps"
fi
if [[ $DEVICE == cuda* ]] && { [[ -n ${DREAMER:-} ]] || [[ " ${PARTS:-} " == *" dreamer "* ]]; }; then
  part "DreamerV3 training throughput"
  PYTHONPATH=$new_path python benchmarks/bench_dreamer.py --device cuda --parts throughput --variants compiled \
    --seconds 15 --out "$OUT/dreamer_throughput.json"; check "DreamerV3 throughput"
fi
part "done"
if (( ${#failed[@]} )); then
  printf '== failed parts: %s\n' "${failed[*]}"
  exit 1
fi
