#!/usr/bin/env bash
# Render a ptc HTML report in headless Chromium and save a screenshot (PNG).
# Usage: tools/screenshot_report.sh [REPORT_DIR] [OUT.png]   (defaults: docs/sample-report, docs/sample-report.png)
# Needs Debian's chromium (apt-get install chromium). Exits non-zero when the page did not render.
set -euo pipefail
report=${1:-docs/sample-report}
out=${2:-docs/sample-report.png}
page="$(realpath "$report")/index.html"
[ -f "$page" ] || { echo "no $page" >&2; exit 2; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$profile" --hide-scrollbars \
  --window-size=1200,3000 --screenshot="$(realpath -m "$out")" "file://$page" 2>/dev/null
[ -s "$out" ] || { echo "chromium wrote no screenshot" >&2; exit 1; }
echo "$out"
