#!/usr/bin/env bash
# Idempotent: Debian's Chromium for the browser test of the benchmark report page
# (ros2_ws/src/ludo_policy/test/test_benchmark_report.py drives /usr/bin/chromium through
# Playwright's bundled driver; a test tool's own browser download fails on this network).
# Quiet when Chromium is already there; skips with a message when not root.
set -uo pipefail
if [[ -x /usr/bin/chromium ]]; then
  exit 0
fi
if [[ $(id -u) -ne 0 ]]; then
  echo "install-chromium: not root, skipping (the report page's browser test will skip);" \
       "install it with: sudo apt-get install -y chromium" >&2
  exit 0
fi
echo "install-chromium: installing Debian's chromium (browser test of the benchmark report page)"
export DEBIAN_FRONTEND=noninteractive
if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium; } >/dev/null 2>&1; then
  echo "install-chromium: WARNING: apt-get install chromium failed; the report page's browser" \
       "test will skip" >&2
  exit 0
fi
echo "install-chromium: $(/usr/bin/chromium --version 2>/dev/null || echo 'chromium installed')"
