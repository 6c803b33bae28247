#!/usr/bin/env bash
# Runs the Catch2 test binary with its XML reporter, prints each failed assertion with its place,
# and ends with the line CI reads: "N passed, N failed" (test cases, from Catch2's own totals).
# Exits non-zero when any test case failed or the binary did not finish.
set -u
bin=$1
filter=${2:-}
out=$(dirname "$bin")/test-results.xml
args=(-r xml -o "$out" --durations no)
[[ -n "$filter" ]] && args+=("$filter")
echo "running $bin ${filter:+($filter)}"
"$bin" "${args[@]}"
rc=$?
if [[ ! -s "$out" ]] || ! grep -q '<OverallResultsCases' "$out"; then
  echo "run-tests: $bin did not write a complete report to $out (exit $rc); it crashed or was killed" >&2
  echo "0 passed, 1 failed"
  exit 1
fi
# Failed test cases and the failing expressions inside them, for the person reading the log.
awk '
  /<TestCase / { match($0, /name="[^"]*"/); tc = substr($0, RSTART + 6, RLENGTH - 7) }
  /<Expression success="false"/ {
    match($0, /filename="[^"]*"/); f = substr($0, RSTART + 10, RLENGTH - 11)
    match($0, /line="[0-9]*"/); l = substr($0, RSTART + 6, RLENGTH - 7)
    printf "FAILED: %s (%s:%s)\n", tc, f, l; inexp = 1; next }
  inexp && /<Original>/ { getline; gsub(/^[ \t]+/, ""); print "  " $0 }
  inexp && /<Expanded>/ { getline; gsub(/^[ \t]+/, ""); print "  with " $0; inexp = 0 }
  /<FatalErrorCondition|<Exception / { print "FAILED: " tc " (exception or fatal signal)"; getline; print "  " $0 }
' "$out" | sed 's/&quot;/"/g; s/&lt;/</g; s/&gt;/>/g; s/&amp;/\&/g'
line=$(grep '<OverallResultsCases' "$out" | tail -1)
passed=$(sed -E 's/.*successes="([0-9]+)".*/\1/' <<<"$line")
failed=$(sed -E 's/.*failures="([0-9]+)".*/\1/' <<<"$line")
asserts=$(grep '<OverallResults ' "$out" | tail -1 | sed -E 's/.*successes="([0-9]+)".*/\1/')
echo "(${asserts} assertions passed; full report in $out)"
echo "${passed} passed, ${failed} failed"
if [[ "$failed" != 0 || $rc -ne 0 ]]; then exit 1; fi
exit 0
