#!/usr/bin/env bash
# ReportHtml.OpensInChromiumWithEveryImageAndControlWorking: a small `cider run` with two methods
# writes report.html; headless Chromium (Debian's chromium) opens it as report.html#selftest,
# where the page checks that every image decoded and that the slider, flip, error-map, method
# and zoom controls change what is shown; the verdict must be a pass. The page must name no
# network resource. A screenshot is kept as the test's artefact (BUILD/test-artifacts/).
# Usage: test_report_html.sh CIDER_BINARY BUILD_DIR (from the repository root).
set -euo pipefail
cider=$(realpath "$1")
artefacts=$(realpath "$2")/test-artifacts
work=$(mktemp -d /tmp/cider_test_report_html_XXXXXX)
passed=0
finish() { if [ "$passed" = 1 ]; then rm -rf "$work"; else echo "test_report_html: kept $work for inspection" >&2; fi; }
trap finish EXIT
fail() { echo "test_report_html: $*" >&2; exit 1; }
command -v chromium > /dev/null || fail "chromium is not installed (scripts/deps.sh installs it with the test packages)"

python3 tests/tiny_rig.py scenes/rig_default.json "$work/rig.json"
"$cider" run scenes/figurine.gltf --rig "$work/rig.json" --out "$work/run" --methods lm,cider:fast --max-generations 5 \
    --cameras true --atlas 16 --min-samples 8 --quiet > "$work/run.log" 2>&1 || fail "cider run failed: $(tail -5 "$work/run.log")"
page=$work/run/report.html
[ -f "$page" ] || fail "cider run wrote no report.html"
if grep -Eq '(src|href)="(https?:)?//' "$page"; then fail "report.html names a network resource"; fi

browser=(chromium --headless --no-sandbox --disable-gpu --disable-dev-shm-usage --hide-scrollbars --user-data-dir="$work/profile")
"${browser[@]}" --virtual-time-budget=20000 --dump-dom "file://$page#selftest" > "$work/dom.html" 2> "$work/chromium.log" ||
  fail "chromium failed: $(tail -5 "$work/chromium.log")"
verdict=$(grep -o '<pre id="selftest">[^<]*' "$work/dom.html" | sed 's/<pre id="selftest">//' || true)
echo "test_report_html: $verdict"
case "$verdict" in
  "selftest: pass ("*" images, 2 viewers)") ;;
  *) fail "the page's self-test did not pass: '${verdict:-no verdict: the page script did not run}'" ;;
esac
images=$(echo "$verdict" | sed -E 's/.*\(([0-9]+) images.*/\1/')
plots=$(ls "$work/run/plots"/*.png | wc -l)
[ "$images" -ge $((plots + 4)) ] || fail "$images images on the page, fewer than $plots plots + 2 viewers x 2"

mkdir -p "$artefacts"
"${browser[@]}" --window-size=1300,4200 --screenshot="$artefacts/report_html.png" "file://$page" > /dev/null 2>> "$work/chromium.log"
[ -s "$artefacts/report_html.png" ] || fail "no screenshot was written"
passed=1
echo "test_report_html: screenshot in $artefacts/report_html.png"
