#!/usr/bin/env bash
# Install the OS tools the tests drive when they are missing: headless Chromium and its
# driver (tests/services/test_dashboard_browser.py) and Node.js (tests/services/test_dashboard.py
# runs the page's ES modules). Debian/Ubuntu packages only: nothing is downloaded by Selenium
# or Playwright themselves. Under CI (CI=true) a failed install fails here; elsewhere it
# warns, and the tests that need the tool are skipped (under CI a skip fails: tests/conftest.py).
set -u
packages=()
{ [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; } || packages+=(chromium chromium-driver fonts-liberation)
command -v node >/dev/null 2>&1 || packages+=(nodejs)
[ ${#packages[@]} -eq 0 ] && exit 0

fail() {
  echo "ensure-test-tools: $1" >&2
  [ "${CI:-}" = "true" ] && exit 1
  exit 0
}
command -v apt-get >/dev/null 2>&1 || fail "no apt-get; install ${packages[*]} yourself"
SUDO=""
if [ "$(id -u)" != 0 ]; then
  command -v sudo >/dev/null 2>&1 || fail "not root and no sudo; cannot install ${packages[*]}"
  SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q && $SUDO apt-get install -y -q --no-install-recommends "${packages[@]}" \
  || fail "installing ${packages[*]} failed"
