#!/usr/bin/env bash
# The README's test command: installs what is missing, then runs the test suite.
set -euo pipefail
source "$(dirname "$0")/bootstrap.sh"
exec python -m pytest "$@"
