#!/usr/bin/env bash
# The test suite: bootstraps the venv when missing or stale, then runs pytest on tests/.
# Extra arguments go to pytest (e.g. tools/run_tests.sh -k conversions).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/tools/bootstrap.sh" --quiet
source "$repo/tools/env.sh"
cd "$repo"
# the source folders are not importable as bin_picking.*: keep the repo root off sys.path
# so the installed package is the one imported
export PYTHONSAFEPATH=1
exec python -m pytest "$@"
