#!/usr/bin/env bash
# Stages what the GPU machine lacks for benchmarks/bench_dmc.py (DreamerV3 on dm_control) in ONE
# call: dm_control 1.0.50 with MuJoCo 3.17.0 (dm_control does not load its suite with the
# excavation's MuJoCo 4.x: MjModel has no flex_vertedge) and the pure-Python or small binary
# packages its suite imports, as cp312 manylinux wheels unpacked and packed with xz (~30 MiB).
# dm_control's locomotion/ assets (39 MB of its 56 MB wheel) are left out: dm_control.suite does
# not load them. The GPU machine already has numpy, scipy, torch, matplotlib and typing-extensions.
#
#   scripts/stage_dmc.sh                  # writes .stage/dmc/{site.tar.xz,install.sh}
#
# Then, on the GPU machine (one call; the folder is ignored by git, so carry it):
#   carry [".stage/dmc"]
#   command: bash .stage/dmc/install.sh && export PYTHONPATH=/tmp/dmc_site MUJOCO_GL=disable && ...
# /tmp/dmc_site stays only while that machine is held (it goes back ~30 s after a call ends).
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
STAGE=$ROOT/.stage/dmc
rm -rf "$STAGE" && mkdir -p "$STAGE/dl" "$STAGE/site"
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d "$STAGE/dl" \
  dm_control==1.0.50 mujoco==3.17.0 absl-py==2.5.1 dm-env==2.0 dm-tree==0.1.10 lxml==6.2.1 \
  pyparsing==3.3.4 requests==2.34.2 urllib3==2.8.1 idna==3.22 certifi==2026.10.19.post1 \
  charset-normalizer==3.5.3
for wheel in "$STAGE"/dl/*.whl; do
  python3 -m zipfile -e "$wheel" "$STAGE/site"
done
rm -rf "$STAGE/site/dm_control/locomotion" "$STAGE/dl"
tar -C "$STAGE/site" -cf - . | xz -9 -T0 > "$STAGE/site.tar.xz"
rm -rf "$STAGE/site"
cat > "$STAGE/install.sh" <<'EOF'
#!/usr/bin/env bash
# Unpacks the staged dm_control site-packages into /tmp/dmc_site and checks that the suite loads.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
mkdir -p /tmp/dmc_site
if command -v xz >/dev/null; then
  xz -d -T0 < "$here/site.tar.xz" | tar -x -C /tmp/dmc_site
else
  python3 -c "import lzma, sys, tarfile; tarfile.open(fileobj=lzma.open(sys.argv[1])).extractall('/tmp/dmc_site')" "$here/site.tar.xz"
fi
MUJOCO_GL=disable PYTHONPATH=/tmp/dmc_site python3 -c \
  "import mujoco; from dm_control import suite; suite.load('walker', 'walk').reset(); print('staged dm_control with mujoco', mujoco.__version__)"
EOF
du -sh "$STAGE"/site.tar.xz
