#!/usr/bin/env bash
# Everything drake_skin needs on a fresh Debian machine with Python >= 3.11:
# system packages (apt-get, as root), then a virtual environment `.venv` in the
# checkout holding the package (editable) with its test and ray extras.  The
# environment does not see the machine's own site-packages, so a dependency that
# pyproject.toml does not declare is missing there too.  Idempotent; safe to
# run again.  Enter the environment with `. .venv/bin/activate`, or call
# `.venv/bin/drake-skin` and `.venv/bin/python` directly.
#
#   PYTHON=python3.13 bash tools/setup.sh    # choose the interpreter (default python3)
#   VENV=/tmp/env bash tools/setup.sh         # choose the environment's folder
#   PIP_CONSTRAINT=FILE                       # pip's own variable: pin versions
#
# An existing environment made by another Python version is replaced.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  need=()
  command -v dot >/dev/null 2>&1 || need+=(graphviz)
  command -v chromium >/dev/null 2>&1 || need+=(chromium)
  if [ ${#need[@]} -gt 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  fi
fi

want=$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
have=$([ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c \
  'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)
if [ "$have" != "$want" ]; then
  rm -rf "$VENV"
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -e '.[test,ray]'
echo "drake_skin is installed in $VENV (Python $want); enter it with: . $VENV/bin/activate" >&2
