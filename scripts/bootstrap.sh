#!/usr/bin/env bash
# Creates .venv with Python >= 3.12 and installs the project into it (make setup/test/demo).
set -euo pipefail
venv="${1:-.venv}"

is_new_enough() { "$1" -c 'import sys; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; }

find_python() {
  local c
  for c in "${PYTHON:-}" python3.14 python3.13 python3.12 python3; do
    [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 && is_new_enough "$c" && { command -v "$c"; return; }
  done
  # pyenv shims fail unless the version is selected; use the installed interpreters directly.
  for c in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.1[2-9]*/bin/python3 /usr/local/bin/python3.1[2-9] /usr/bin/python3.1[2-9]; do
    [ -x "$c" ] && is_new_enough "$c" && { echo "$c"; return; }
  done
  return 1
}

if [ -x "$venv/bin/python" ] && ! is_new_enough "$venv/bin/python"; then
  echo "bootstrap: $venv has an old Python; recreating it"
  rm -rf "$venv"
fi
if [ ! -x "$venv/bin/python" ]; then
  if ! py=$(find_python); then
    echo "error: ftd-pipeline needs Python 3.12 or newer (LeRobot 0.6 does) and none was found." >&2
    echo "       Install one (e.g. 'pyenv install 3.12' or your distribution's python3.12 with venv)," >&2
    echo "       or point PYTHON at it: make test PYTHON=/path/to/python3.12" >&2
    exit 1
  fi
  echo "bootstrap: creating $venv with $py ($("$py" --version))"
  "$py" -m venv "$venv" || { echo "error: '$py -m venv' failed: install the venv module (e.g. apt-get install python3.12-venv)" >&2; exit 1; }
fi
"$venv/bin/python" -m pip install --quiet --upgrade pip
echo "bootstrap: installing ftd-pipeline and its dependencies (torch, lerobot, dm-control, mujoco; several GB the first time)"
"$venv/bin/python" -m pip install --quiet -e ".[dev]"
