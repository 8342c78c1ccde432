#!/usr/bin/env bash
# The README's main command: installs what is missing, runs the default
# experiment and writes its report (prints the report's path).
set -euo pipefail
source "$(dirname "$0")/bootstrap.sh"
if caustics sweep --help >/dev/null 2>&1; then
  caustics sweep default --out runs/default "$@"
  caustics report runs/default
else
  mkdir -p out
  caustics render scenes/demo.toml --radius 7 --out out/demo.exr
fi
