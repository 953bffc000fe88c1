#!/usr/bin/env bash
# Run the test suite in .venv (created on first run). Extra arguments go to
# pytest, e.g. `bash scripts/run_tests.sh test/test_package_build.py -x`.
# Without path arguments pytest runs the `test` folder (testpaths in pyproject.toml).
# Exits non-zero when a test fails and also when no test was collected.
set -euo pipefail
# shellcheck source=scripts/_venv.sh
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
cd "$REPO_ROOT"

# Small dense solves dominate here; BLAS threads only contend on 2 cores.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
rc=0
"$VENV/bin/python" -m pytest -q -ra --timeout=600 "$@" || rc=$?
if [[ $rc -eq 5 ]]; then
    echo "run_tests.sh: pytest collected no tests (exit code 5); treating that as a failure" >&2
    exit 1
fi
exit "$rc"
