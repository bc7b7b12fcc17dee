#!/usr/bin/env bash
# Stages what the GPU machine lacks for this project's Warp benchmarks in two calls, where
# ../shared/device/stage-wheels.sh needs three or more for warp alone (its wheel is 149 MB and one
# call carries 64 MiB).
#
#   scripts/stage_device.sh                      # warp-lang only (bench_granular, the renderer)
#   scripts/stage_device.sh mujoco==4.0.1 ...    # plus these wheels, unpacked beside it (fetched
#                                                # without dependencies: name those too; every
#                                                # wheel grows both halves, 64 MiB a call at most)
#   STAGE_OLD=e4a473f scripts/stage_device.sh    # plus that commit's solver and benchmark in
#                                                # .stage/old, for an A/B (benchmarks/gpu_session.sh)
#   STAGE_EXCAVATION=1 scripts/stage_device.sh   # plus what the in-process excavation environment
#                                                # needs there (MuJoCo, Pinocchio and its cmeel
#                                                # libraries, example-robot-data's Panda, trimesh,
#                                                # manifold3d, gymnasium), trimmed to what they load
#                                                # at run time: about 26 MiB more, still two calls
#
# How it fits:
# - warp-lang is repacked without warp-clang.so (69 MB, Warp's CPU kernel compiler: CUDA kernels
#   compile with the NVRTC inside warp.so), its examples and its tests, as one tar.xz (about 76 MiB)
#   cut in two halves, .stage/c1 and .stage/c2. On the GPU machine, kernels on device "cpu" cannot
#   compile: everything must run on cuda.
# - The project's Warp modules are compiled here ahead of time for sm_90 (H100 and H200), cubin and
#   PTX, into .stage/kernels (about 1 MiB, Warp's kernel-cache layout), so the first process there
#   loads them instead of compiling. A module whose source changes afterwards compiles there as usual.
#
# Then, on ONE warm machine (it goes back about 30 s after a call ends; a fresh one starts bare):
#   call 1: carry [".stage/c1"]
#           command: mkdir -p /tmp/parts && cp .stage/c1/* /tmp/parts/
#   call 2: carry [".stage/c2", ".stage/kernels", ".stage/old"]
#           command: bash .stage/c2/install.sh && bash benchmarks/gpu_session.sh
#           (or, for one benchmark: export PYTHONPATH=/tmp/site:$PWD/regolith_sim
#            WARP_CACHE_PATH=$PWD/.stage/kernels && python benchmarks/bench_granular.py ...)
# A later call on that machine starts with the same export. If it went back, start again at call 1.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
PY=${PYTHON:-$ROOT/.venv/bin/python}
[[ -x "$PY" ]] || { echo "stage_device: run scripts/setup.sh first (needs $PY)" >&2; exit 1; }
WARP_VERSION=$("$PY" -c "import warp; print(warp.__version__)")
STAGE=$ROOT/.stage
if [[ -n "${STAGE_OLD:-}" ]]; then   # before minutes of packing, not after
  git rev-parse --verify --quiet "$STAGE_OLD^{commit}" >/dev/null || { echo "stage_device: no commit $STAGE_OLD" >&2; exit 1; }
fi
rm -rf "$STAGE" && mkdir -p "$STAGE/dl" "$STAGE/site" "$STAGE/c1" "$STAGE/c2"

wheels=("warp-lang==$WARP_VERSION" "$@")
if [[ -n "${STAGE_EXCAVATION:-}" ]]; then
  # the versions this tree's venv runs; the GPU machine has numpy, scipy, torch, matplotlib,
  # safetensors, tqdm and typing-extensions already (mujoco's viewer wheels are left out: nothing
  # here opens a window)
  mapfile -t -O "${#wheels[@]}" wheels < <("$PY" - <<'PYEOF'
from importlib.metadata import version
for name in ("mujoco", "mujoco-core", "pin", "libpinocchio", "coal", "libcoal", "eigenpy", "cmeel-boost",
             "cmeel-urdfdom", "cmeel-console-bridge", "cmeel-tinyxml2", "cmeel-assimp", "cmeel-zlib",
             "cmeel-octomap", "cmeel-qhull", "example-robot-data", "trimesh", "manifold3d", "gymnasium",
             "farama-notifications"):
    print(f"{name}=={version(name)}")
PYEOF
)
fi
# the GPU machine runs CPython 3.12 on x86_64 manylinux
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d "$STAGE/dl" "${wheels[@]}"
for wheel in "$STAGE"/dl/*.whl; do
  "$PY" -m zipfile -e "$wheel" "$STAGE/site"
done
rm -rf "$STAGE/site/warp/bin/warp-clang.so" "$STAGE/site/warp/examples" "$STAGE/site/warp/tests"
prefix=$STAGE/site/cmeel.prefix
if [[ -d $prefix ]]; then
  # Of the cmeel prefix (about 800 MB unpacked), keep the Python packages, the shared libraries
  # their extension modules load (ldd, from their RPATHs) and the Panda's description; headers,
  # static libraries, tools and the other robots go.
  needed=$(find "$prefix/lib/python3.12" -name '*.so*' -print0 | xargs -0 ldd 2>/dev/null \
           | grep -o "$prefix/[^ ]*" | xargs -rn1 basename | sort -u)
  [[ -n $needed ]] || { echo "stage_device: ldd found no libraries of the cmeel prefix" >&2; exit 1; }
  for f in "$prefix"/lib/*; do
    name=$(basename "$f")
    if [[ -d $f ]]; then [[ $name == python3.12 ]] || rm -rf "$f"
    elif ! grep -qxF "$name" <<<"$needed"; then rm -f "$f"; fi
  done
  rm -rf "$prefix/include" "$prefix/bin" "$STAGE"/site/*.data "$STAGE/site/mujoco/doc"
  find "$prefix/share" -mindepth 1 -maxdepth 1 ! -name example-robot-data -exec rm -rf {} +
  find "$prefix/share/example-robot-data/robots" -mindepth 1 -maxdepth 1 ! -name panda_description -exec rm -rf {} +
fi
echo "stage_device: packing $(du -sh "$STAGE/site" | cut -f1) with xz (a few minutes on 2 cores)" >&2
tar -C "$STAGE/site" -cf - . | xz -9 -T0 > "$STAGE/site.tar.xz"
split -n 2 -d "$STAGE/site.tar.xz" "$STAGE/part."
mv "$STAGE/part.00" "$STAGE/c1/" && mv "$STAGE/part.01" "$STAGE/c2/"
cat > "$STAGE/c2/install.sh" <<'EOF'
#!/usr/bin/env bash
# Unpacks the staged site-packages into /tmp/site (call 1 left the first half in /tmp/parts).
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
[[ -f /tmp/parts/part.00 ]] || { echo "install.sh: /tmp/parts/part.00 missing: run call 1 on this machine first" >&2; exit 1; }
mkdir -p /tmp/site
if command -v xz >/dev/null; then
  cat /tmp/parts/part.00 "$here/part.01" | xz -d -T0 | tar -x -C /tmp/site
else
  python3 -c "import io, lzma, sys, tarfile
data = open('/tmp/parts/part.00', 'rb').read() + open(sys.argv[1], 'rb').read()
tarfile.open(fileobj=io.BytesIO(lzma.decompress(data))).extractall('/tmp/site')" "$here/part.01"
fi
PYTHONPATH=/tmp/site python3 -c "import warp; print('staged warp', warp.__version__)"
if [[ -d /tmp/site/cmeel.prefix ]]; then   # Pinocchio's packages sit in the cmeel prefix (a .pth that PYTHONPATH skips)
  PYTHONPATH=/tmp/site:/tmp/site/cmeel.prefix/lib/python3.12/site-packages python3 -c \
    "import mujoco, pinocchio; print('staged mujoco', mujoco.__version__, 'pinocchio', pinocchio.__version__)"
fi
EOF
rm -rf "$STAGE/dl" "$STAGE/site" "$STAGE/site.tar.xz"

WARP_CACHE_PATH=$STAGE/kernels "$PY" "$ROOT/scripts/aot_kernels.py" --arch 90
if [[ -n "${STAGE_OLD:-}" ]]; then
  mkdir -p "$STAGE/old"
  # what its benchmarks import; the whole environment's (bench_env.py) where that commit has it
  old_paths=(regolith_sim benchmarks/bench_granular.py)
  for path in regolith_contract regolith_osc_controller regolith_policy benchmarks/bench_env.py; do
    git cat-file -e "$STAGE_OLD:$path" 2>/dev/null && old_paths+=("$path")
  done
  git archive "$STAGE_OLD" "${old_paths[@]}" | tar -x -C "$STAGE/old"
  git rev-parse --short "$STAGE_OLD" > "$STAGE/old/COMMIT"
  # its modules differ from this tree's: compile them ahead of time too
  WARP_CACHE_PATH=$STAGE/kernels "$PY" - "$STAGE/old/regolith_sim" <<'PYEOF'
import sys
sys.path.insert(0, sys.argv[1])
import warp as wp
wp.config.quiet = True
import regolith_sim.granular  # noqa: F401
for use_ptx in (False, True):
    wp.compile_aot_module("regolith_sim.granular", arch=90, use_ptx=use_ptx)
PYEOF
fi
du -sh "$STAGE"/c1 "$STAGE"/c2 "$STAGE"/kernels
