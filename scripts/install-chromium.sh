#!/usr/bin/env bash
# Installs headless Chromium and its WebDriver from Debian (packages `chromium` and
# `chromium-driver`) when they are missing, for the report's browser test
# (crates/cli/tests/report_browser.rs). Prints the versions found.
#
#   scripts/install-chromium.sh
#
# Needs root (or sudo) only when something is missing; does nothing otherwise.
set -euo pipefail

if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
    chromium --version
    chromedriver --version
    exit 0
fi

if [ "$(id -u)" -eq 0 ]; then
    as_root=()
elif command -v sudo >/dev/null 2>&1; then
    as_root=(sudo)
else
    echo "install-chromium.sh: chromium or chromedriver is missing and neither root nor sudo is available;" >&2
    echo "install the Debian packages chromium and chromium-driver" >&2
    exit 1
fi

export DEBIAN_FRONTEND=noninteractive
"${as_root[@]}" apt-get update -q
"${as_root[@]}" apt-get install -y -q --no-install-recommends chromium chromium-driver
chromium --version
chromedriver --version
