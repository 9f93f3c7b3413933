#!/usr/bin/env bash
# Install the test dependencies into .venv (Python extras; Debian's Chromium for the HTML
# replay test when running as root with apt) and run the default test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -m slow`. The tests run in
# $DARL_TEST_WORKERS pytest-xdist processes (default 2, one per core of the development
# machine; 0 runs them in this process), each test module whole in one of them (--dist
# loadfile: module fixtures are built once); `-n N` among the arguments wins.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test]'
if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && apt-get install -y -qq chromium chromium-driver >/dev/null) \
      || echo "warning: could not install chromium; the HTML replay test will be skipped" >&2
  else
    echo "warning: chromium/chromedriver not found; the HTML replay test will be skipped" >&2
  fi
fi
exec .venv/bin/python -m pytest -n "${DARL_TEST_WORKERS:-2}" --dist loadfile "$@"
