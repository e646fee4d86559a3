#!/usr/bin/env bash
# Installs what the browser test needs from Debian's packages: Chromium and its ChromeDriver.
# Idempotent and quiet when they are there already; `make test` and .ci/run call it before pytest.
# The browser is never downloaded by a test tool (no `playwright install`): the test drives this one.
set -euo pipefail

if [[ -x /usr/bin/chromium ]]; then
    exit 0
fi
if [[ $(id -u) -ne 0 ]]; then
    echo "tests/browser/install.sh: /usr/bin/chromium is missing; run me as root to apt-get install it" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends chromium chromium-driver fonts-dejavu-core >/dev/null
/usr/bin/chromium --version
