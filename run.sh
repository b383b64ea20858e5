#!/usr/bin/env bash
# twingrasp's one entry point on a fresh machine: sets up what it needs, then runs what you ask.
#   ./run.sh demo [ARGS...]   run the simulated TWINBOT mission (twingrasp demo)
#   ./run.sh test             lint, type-check and the whole test suite
#   ./run.sh bench [--quick]  the benchmarks (results go in benchmarks/RESULTS.md by hand)
#   ./run.sh setup            only set up (.venv with the project, Debian's libusb for open3d)
#   ./run.sh twingrasp ARGS   any twingrasp command inside the project's environment
set -euo pipefail
cd "$(dirname "$0")"
VENV=.venv
PY=${PYTHON:-python3}

need_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

setup_system() {
  # open3d's import needs libusb-1.0 (Debian package libusb-1.0-0).
  if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "setup: installing Debian's libusb-1.0-0 (needed by open3d)" >&2
    need_root apt-get update -qq
    need_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  fi
}

setup_python() {
  local stamp="$VENV/.twingrasp-installed" want
  want=$(sha256sum pyproject.toml | cut -c1-16)
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$VENV/bin/twingrasp" ]; then
    return
  fi
  echo "setup: creating $VENV and installing twingrasp with its dev tools (a few minutes the first time)" >&2
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e '.[dev]'
  echo "$want" > "$stamp"
}

setup() { setup_system; setup_python; }

cmd=${1:-help}
shift || true
case "$cmd" in
  setup) setup ;;
  test)
    setup
    echo "== ruff" && "$VENV/bin/ruff" check schemas services agents tests benchmarks
    echo "== mypy" && "$VENV/bin/mypy"
    echo "== pytest" && "$VENV/bin/python" -m pytest "$@"
    ;;
  demo) setup; exec "$VENV/bin/twingrasp" demo "$@" ;;
  bench)
    setup
    for b in benchmarks/bench_*.py; do echo "== $b"; "$VENV/bin/python" "$b" "$@"; done
    ;;
  twingrasp) setup; exec "$VENV/bin/twingrasp" "$@" ;;
  *) sed -n '2,8p' "$0"; exit 2 ;;
esac
