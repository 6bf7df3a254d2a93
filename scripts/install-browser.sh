#!/usr/bin/env bash
# Installs what the dashboard's browser test (tests/e2e/test_dashboard_browser.py) needs, idempotently:
#   - Debian's chromium at /usr/bin/chromium (apt-get, only when it is missing; needs root or sudo);
#   - Playwright for Python in the project's venv (only the Python package: Playwright drives the system
#     chromium, so `playwright install` -- which downloads a browser build of its own -- is never run).
# Usage: scripts/install-browser.sh            (VENV=.venv by default; PLAYWRIGHT_SPEC to pin a version)
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PLAYWRIGHT_SPEC="${PLAYWRIGHT_SPEC:-playwright>=1.40}"

if [ -x /usr/bin/chromium ]; then
    echo "chromium: present ($(/usr/bin/chromium --version 2>/dev/null || echo 'version unknown'))"
else
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || { echo "error: need root (or sudo) to apt-get install chromium" >&2; exit 1; }
        SUDO="sudo"
    fi
    echo "chromium: installing Debian's package"
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends chromium fonts-dejavu-core
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "error: no virtual environment at $VENV (run 'make install' first, or set VENV=...)" >&2
    exit 1
fi
if "$VENV/bin/python" -c "import playwright.sync_api" 2>/dev/null; then
    echo "playwright: present ($("$VENV/bin/python" -m pip show playwright 2>/dev/null | sed -n 's/^Version: //p'))"
else
    echo "playwright: installing into $VENV"
    "$VENV/bin/python" -m pip install -q "$PLAYWRIGHT_SPEC"
fi
