#!/usr/bin/env bash
# The demo: sets up .venv from requirements/sim.txt (skipped when up to date), then renders
# the scenario gallery to PNG files under out/gallery and prints their paths.
# Extra arguments go to mrnav-gallery (a later --out wins), e.g.
#   bash scripts/demo.sh --out /tmp/gallery
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# shellcheck source=scripts/_venv.sh
source scripts/_venv.sh requirements/sim.txt

echo "[mrnav demo] mrnav-gallery --out out/gallery $*" >&2
exec mrnav-gallery --out out/gallery "$@"
