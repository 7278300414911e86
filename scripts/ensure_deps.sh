#!/usr/bin/env bash
# Installs what the harness needs on a fresh Debian machine (POV-Ray 3.7 from
# Debian's package `povray`; the Python package and its dependencies into .venv),
# or stops with a message that says what to install.  Sourced by run.sh and test.sh.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# apt_install WHAT PACKAGE...: install Debian packages as root, else return 1 (the caller says what to do)
apt_install() {
  local what=$1; shift
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing $what..." >&2
    # called in an `||` list, where set -e is off: a failed apt-get still stops the script
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null; } || {
      echo "error: apt-get could not install $*" >&2
      exit 1
    }
  else
    return 1
  fi
}

if ! command -v povray >/dev/null 2>&1; then
  apt_install "POV-Ray (Debian package povray)" povray || {
    echo "error: POV-Ray 3.7 is missing; install it with: sudo apt-get install povray" >&2
    exit 1
  }
fi

# pyvista renders its surface figures off screen through EGL (Mesa's software renderer)
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
  apt_install "EGL and Mesa (for off-screen pyvista figures)" libegl1 libegl-mesa0 libgl1-mesa-dri ||
    echo "warning: libEGL is missing, pyvista figures will fail; install: sudo apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri" >&2
fi

# a headless browser for the report-page test (tests/test_html_report.py, marker requires_chromium)
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  apt_install "Chromium (Debian package chromium, for the report-page test)" chromium ||
    echo "warning: Chromium is missing, the report-page browser test will be skipped; install: sudo apt-get install chromium" >&2
fi

if ! command -v python3 >/dev/null 2>&1; then
  echo "error: python3 (3.10 or newer) is missing; install it with: sudo apt-get install python3 python3-venv" >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv || {
    echo "error: could not create a virtual environment; install it with: sudo apt-get install python3-venv" >&2
    exit 1
  }
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]' 'tox>=4'
