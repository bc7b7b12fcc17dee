#!/usr/bin/env bash
# The GPU figures that issues #4 and #8 still need, in one command on the GPU machine, the most
# wanted first. Each part writes its JSON under $OUT when it ends and the log says when each part
# began, so a call stopped at its limit (or at the session's last device second) keeps what is done.
#
#   here:   scripts/stage_device.sh             (STAGE_OLD=<commit> also stages that commit's solver)
#   there:  call 1 and 2 of stage_device.sh's header, call 2 ending in:  bash benchmarks/gpu_session.sh
#
# Parts (PARTS="new profile tests old settings env dreamer", any of them; default all but dreamer):
# (1) new: granular, 16 envs x 100k, one-step adaptive lists with resting lists kept, the default 4
#     substeps x 4 iterations and 2 x 4 (the setting that meets the paper's real-time target, README),
#     on the settled pile dug by the plate, the collapsing pyramid and the pile at rest, quiet
#     particles skipped by the default rule (off on CUDA) and on; (2) profile: GPU time per kernel of
#     the settled scene at both settings; (3) tests: the granular tests on CUDA at the defaults and
#     with 2 x 4 as the default (a copy of regolith_sim with GranularConfig's substeps edited);
#     (4) old: the staged old solver (.stage/old) at OLD_ARGS (default 4 x 2, what e4a473f's
#     benchmark takes: its lists serve one step each, it has no --neighbor-steps), for an A/B on one
#     card; (5) settings: 4 x 2 and 2 x 2 (the cheaper settings of README's table); (6) dreamer (or
#     DREAMER=1): DreamerV3 training throughput (paper_proprio, train ratio 256, compiled).
#     (7) env: the whole excavation environment (bench_env.py: arms, controllers, particles, task),
#     16 x 100k at 2 x 4 (and the staged old commit's, where .stage/old has its bench_env.py), then
#     4 x 4 and 1 env x 100k (needs STAGE_EXCAVATION=1 staging).
# ROUNDS=2 repeats parts 1, 4 and 7's A/B, interleaved, for a second round on the same card.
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
new_path=$SITE:$SITE/cmeel.prefix/lib/python3.12/site-packages:$ROOT/regolith_sim:$ROOT/regolith_osc_controller:$ROOT/regolith_contract
new_path=$new_path:$ROOT/regolith_policy:$ROOT/tests
start=$(date +%s)
failed=()
want() { [[ " ${PARTS:-all} " == *" all "* || " ${PARTS:-all} " == *" $1 "* ]]; }
part() { echo "== $1, at $(( $(date +%s) - start )) s"; }
check() { local rc=$?; [[ $rc == 0 ]] || { failed+=("$1 (exit $rc)"); echo "== FAILED: $1 (exit $rc)"; }; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader 2>/dev/null
B="--device $DEVICE --envs $ENVS --particles $PARTICLES --steps $STEPS --lists adaptive"

for round in $(seq 1 "${ROUNDS:-1}"); do
if want new; then
part "granular, this solver, round $round"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --scene settled collapse rest --neighbor-steps 1 \
  --skip-quiet auto on --out "$OUT/granular_new_r$round.json"; check "granular, 4 x 4"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 2 --iterations 4 --scene settled collapse rest \
  --neighbor-steps 1 --out "$OUT/granular_new_2x4_r$round.json"; check "granular, 2 x 4"
fi
if [[ -d .stage/old ]] && want old; then
  part "granular, the staged old solver ($(cat .stage/old/COMMIT 2>/dev/null)), round $round"
  # its benchmark puts its own regolith_sim first on the path
  PYTHONPATH=$SITE python .stage/old/benchmarks/bench_granular.py $B ${OLD_ARGS:---substeps 4 --iterations 2} \
    --scene collapse settled --out "$OUT/granular_old_r$round.json"; check "granular, old solver"
fi
done
if [[ $DEVICE == cuda* ]] && want profile; then
  part "granular, GPU time per kernel, settled scene, 4 x 4 and 2 x 4"
  PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --scene settled --neighbor-steps 1 --profile \
    --out "$OUT/granular_profile.json"; check "granular profile"
  PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 2 --iterations 4 --scene settled \
    --neighbor-steps 1 --profile --out "$OUT/granular_profile_2x4.json"; check "granular profile 2 x 4"
fi
if want tests; then
part "granular tests, defaults"
PYTHONPATH=$new_path python -m pytest -q -p no:cacheprovider -rf tests/test_granular.py 2>&1 | tail -15
check "granular tests"
part "granular tests, 2 x 4 as the default"
rm -rf /tmp/regolith_sim_2x4 && cp -r "$ROOT/regolith_sim" /tmp/regolith_sim_2x4
sed -i 's/^    substeps: int = 4 /    substeps: int = 2 /' /tmp/regolith_sim_2x4/regolith_sim/granular/config.py
path_2x4=${new_path/$ROOT\/regolith_sim:/\/tmp\/regolith_sim_2x4:}  # the copy instead of this regolith_sim
PYTHONPATH=$path_2x4 python -c \
  "from regolith_sim.granular import GranularConfig as G; import regolith_sim; print(regolith_sim.__file__, G().substeps, G().iterations)"
PYTHONPATH=$path_2x4 python -m pytest -q -p no:cacheprovider -rf \
  tests/test_granular.py 2>&1 | tail -15
check "granular tests, 2 x 4"
fi
if want env; then
  E="--device $DEVICE --particles $PARTICLES --steps ${ENV_STEPS:-100} --warmup 10"
  for round in $(seq 1 "${ROUNDS:-1}"); do
    part "whole environment, this tree, 2 x 4, round $round"
    PYTHONPATH=$new_path python benchmarks/bench_env.py $E --envs "$ENVS" --substeps 2 --iterations 4 \
      --out "$OUT/env_new_2x4_r$round.json"; check "env, 2 x 4"
    if [[ -f .stage/old/benchmarks/bench_env.py ]]; then
      part "whole environment, the staged old tree ($(cat .stage/old/COMMIT)), 2 x 4, round $round"
      PYTHONPATH=$SITE:$SITE/cmeel.prefix/lib/python3.12/site-packages python .stage/old/benchmarks/bench_env.py $E \
        --envs "$ENVS" --substeps 2 --iterations 4 --out "$OUT/env_old_2x4_r$round.json"; check "env, old tree"
    fi
  done
  part "whole environment, this tree, 4 x 4 and 1 env at 2 x 4"
  PYTHONPATH=$new_path python benchmarks/bench_env.py $E --envs "$ENVS" --substeps 4 --iterations 4 \
    --out "$OUT/env_new_4x4.json"; check "env, 4 x 4"
  PYTHONPATH=$new_path python benchmarks/bench_env.py $E --envs 1 --substeps 2 --iterations 4 \
    --out "$OUT/env_new_1env.json"; check "env, 1 env"
fi
if want settings; then
part "granular, this solver, 4 x 2 and 2 x 2"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 4 --iterations 2 --scene settled collapse \
  --neighbor-steps 1 --out "$OUT/granular_new_4x2.json"; check "granular, 4 x 2"
PYTHONPATH=$new_path python benchmarks/bench_granular.py $B --substeps 2 --iterations 2 --scene settled collapse \
  --neighbor-steps 1 --out "$OUT/granular_new_2x2.json"; check "granular, 2 x 2"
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
