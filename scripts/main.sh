#!/usr/bin/env bash
# The README's main command: installs what is missing, runs the default experiment
# (resuming runs/default if it exists) and writes its report, printing the report's path.
# Extra arguments go to `caustics sweep` (e.g. --workers 2).
set -euo pipefail
source "$(dirname "$0")/bootstrap.sh"
caustics sweep default --out runs/default "$@"
caustics report runs/default
