# shellcheck shell=bash
# Create or reuse the project's virtual environment in <repo>/.venv.
# Sourced by run_session.sh and run_tests.sh; after it, $REPO_ROOT and $VENV are
# set and $VENV/bin is first on PATH.
#
# Each step runs only when needed, so a second run costs a few hashes:
#   - the venv is (re)created when missing, broken, or made for another folder;
#   - pip is upgraded once, right after creation;
#   - requirements.txt is installed (under constraints.txt, the full pinned set) when
#     either file's sha256 differs from the last install;
#   - the package is installed editable (pip install -e .) when setup.py,
#     setup.cfg or pyproject.toml changed, or when it is not installed.

set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
VENV="$REPO_ROOT/.venv"

_venv_say() { printf '%s\n' "$*" >&2; }

_venv_find_python() {
    local candidate
    for candidate in python3.11 python3; do
        if command -v "$candidate" >/dev/null 2>&1 &&
            "$candidate" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
            command -v "$candidate"
            return 0
        fi
    done
    _venv_say "error: need Python 3.11 or newer (python3.11, or python3 >= 3.11) on PATH"
    return 1
}

_venv_hash() {  # sha256 of the given files' contents (missing files hash as absent)
    local f
    for f in "$@"; do
        if [[ -f "$REPO_ROOT/$f" ]]; then
            printf '%s ' "$f"
            sha256sum <"$REPO_ROOT/$f"
        else
            printf '%s absent\n' "$f"
        fi
    done | sha256sum | cut -d' ' -f1
}

_venv_usable() {
    [[ -x "$VENV/bin/python" ]] &&
        "$VENV/bin/python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null &&
        [[ "$(cat "$VENV/.repo_root" 2>/dev/null)" == "$REPO_ROOT" ]]
}

_venv_setup() {
    local python req_hash pkg_hash

    if ! _venv_usable; then
        python="$(_venv_find_python)"
        if [[ -e "$VENV" ]]; then
            _venv_say "recreating .venv (missing, broken or made for another folder; ~1 min)"
        else
            _venv_say "setting up .venv (first run, ~1 min)"
        fi
        "$python" -m venv --clear "$VENV"
        printf '%s\n' "$REPO_ROOT" >"$VENV/.repo_root"
    fi

    if [[ ! -f "$VENV/.pip-upgraded" ]]; then
        _venv_say "installing pip 26.3 in .venv"
        "$VENV/bin/python" -m pip install --quiet pip==26.3 >&2  # pinned like the rest
        : >"$VENV/.pip-upgraded"
    fi

    req_hash="$(_venv_hash requirements.txt constraints.txt)"
    if [[ "$(cat "$VENV/.requirements.sha256" 2>/dev/null)" != "$req_hash" ]]; then
        _venv_say "installing requirements.txt into .venv"
        rm -f "$VENV/.requirements.sha256" "$VENV/.package.sha256"
        "$VENV/bin/python" -m pip install --quiet -r "$REPO_ROOT/requirements.txt" \
            -c "$REPO_ROOT/constraints.txt" >&2
        printf '%s\n' "$req_hash" >"$VENV/.requirements.sha256"
    fi

    pkg_hash="$(_venv_hash setup.py setup.cfg pyproject.toml)"
    if [[ "$(cat "$VENV/.package.sha256" 2>/dev/null)" != "$pkg_hash" ]] ||
        ! "$VENV/bin/python" -c 'import importlib.metadata as m; m.distribution("aeroelastic_twin")' 2>/dev/null; then
        _venv_say "installing aeroelastic_twin into .venv (editable)"
        rm -f "$VENV/.package.sha256"
        # --no-build-isolation: build with the pinned setuptools already in the venv.
        "$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e "$REPO_ROOT" >&2
        printf '%s\n' "$pkg_hash" >"$VENV/.package.sha256"
    fi
}

# Serialise concurrent first runs (e.g. tests and a session started together).
_venv_lock="${TMPDIR:-/tmp}/aeroelastic_twin-venv-$(printf '%s' "$REPO_ROOT" | sha256sum | cut -c1-16).lock"
if command -v flock >/dev/null 2>&1; then
    exec {_venv_lock_fd}>"$_venv_lock"
    flock "$_venv_lock_fd"
    _venv_setup
    flock -u "$_venv_lock_fd"
    exec {_venv_lock_fd}>&-
else
    _venv_setup
fi
unset _venv_lock _venv_lock_fd

export VIRTUAL_ENV="$VENV"
export PATH="$VENV/bin:$PATH"
