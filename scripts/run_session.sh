#!/usr/bin/env bash
# Live twin session on the default config (real DDS on this machine). Outputs go
# to ./twin_session_<timestamp>/ in the current folder unless told otherwise;
# `bash scripts/run_session.sh --help` lists the options.
set -euo pipefail
# shellcheck source=scripts/_venv.sh
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"  # small solves: BLAS threads only contend
exec "$VENV/bin/aeroelastic-twin" session "$@"
