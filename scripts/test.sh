#!/usr/bin/env bash
# The README's test command: installs what is missing, then runs the test suite.
set -euo pipefail
# The report tests open the page in a real headless browser (Debian's, not a downloaded one).
export EXTRA_DEBIAN_PACKAGES="${EXTRA_DEBIAN_PACKAGES:-} chromium chromium-driver"
source "$(dirname "$0")/bootstrap.sh"
exec python -m pytest "$@"
