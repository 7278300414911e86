#!/usr/bin/env bash
# The main job on its embedded default: render the 200-slab validation grid with
# POV-Ray and compare it with the closed-form single-scattering solution.
# Writes results/validation/.  Extra arguments go to `python -m harness validate`.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/ensure_deps.sh"
exec .venv/bin/python -m harness validate "$@"
