#!/usr/bin/env bash
# The whole test suite, through tox (tox.ini), with real POV-Ray renders.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/ensure_deps.sh"
exec .venv/bin/tox "$@"
