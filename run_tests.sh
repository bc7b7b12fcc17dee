#!/usr/bin/env bash
# Installs whatever is missing (scripts/setup.sh), then runs the test suite.
# Extra arguments go to pytest, e.g. ./run_tests.sh -k osc -x (ruff, the linter, runs first: ruff.toml)
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
"$ROOT/scripts/setup.sh"
set +u
# shellcheck disable=SC1091
source "$ROOT/env.sh"
set -u
cd "$ROOT"
ruff check --quiet . || { echo "run_tests: ruff found the problems above (ruff check --fix . repairs some)" >&2; exit 1; }
exec python -m pytest tests "$@"
