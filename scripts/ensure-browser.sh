#!/usr/bin/env bash
# Install the OS's headless Chromium and its driver for the dashboard's browser test
# (tests/services/test_dashboard_browser.py) when they are missing. Debian/Ubuntu
# packages only: nothing is downloaded by Selenium or Playwright themselves.
set -u
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "warning: no apt-get; install chromium and chromium-driver yourself for the browser test" >&2
  exit 0
fi
SUDO=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "warning: not root and no sudo; cannot install chromium (the browser test needs it)" >&2
    exit 0
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q && $SUDO apt-get install -y -q --no-install-recommends chromium chromium-driver fonts-liberation \
  || echo "warning: installing chromium failed; the browser test will fail under CI" >&2
exit 0
