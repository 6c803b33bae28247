#!/usr/bin/env bash
# Runs the Catch2 test binary with its XML reporter, prints each failed assertion with its place,
# the time each test file took, the cases skipped (those that called test::Skip: data, a display
# or privileges missing), and ends with the line CI reads: "N passed, N failed" (test cases, from
# Catch2's own totals; skipped cases are not counted as passed). Exits non-zero when any test case
# failed or the binary did not finish.
set -u
bin=$1
filter=${2:-}
out=$(dirname "$bin")/test-results.xml
args=(-r xml -o "$out" --durations yes)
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
# Seconds per test file (the cases' durations summed), slowest first; then the skipped cases.
awk '
  /<TestCase / { match($0, /filename="[^"]*"/); file = substr($0, RSTART + 10, RLENGTH - 11)
                 match($0, /name="[^"]*"/); tc = substr($0, RSTART + 6, RLENGTH - 7); skipped = 0 }
  /SKIPPED: / { if (!skipped) { sub(/^[ \t]*SKIPPED: /, ""); why[tc] = $0; order[++n] = tc }; skipped = 1 }
  /<OverallResult success=/ { match($0, /durationInSeconds="[0-9.e+-]*"/)
                              secs[file] += substr($0, RSTART + 19, RLENGTH - 20); cases[file]++
                              if (skipped && $0 ~ /success="true"/) skipped_ok++ }
  END {
    printf "seconds per test file:\n"
    cmd = "sort -k2 -n -r"
    for (f in secs) printf "  %-32s %8.1f s  %3d cases\n", f, secs[f], cases[f] | cmd
    close(cmd)
    for (i = 1; i <= n; i++) printf "skipped: %s (%s)\n", order[i], why[order[i]]
    printf "%d\n", skipped_ok > "/dev/stderr"
  }
' "$out" 2>"$out.skipped" | sed 's/&quot;/"/g; s/&lt;/</g; s/&gt;/>/g; s/&amp;/\&/g'
skipped=$(cat "$out.skipped" 2>/dev/null || echo 0)
rm -f "$out.skipped"
line=$(grep '<OverallResultsCases' "$out" | tail -1)
passed=$(sed -E 's/.*successes="([0-9]+)".*/\1/' <<<"$line")
failed=$(sed -E 's/.*failures="([0-9]+)".*/\1/' <<<"$line")
passed=$((passed - ${skipped:-0}))
asserts=$(grep '<OverallResults ' "$out" | tail -1 | sed -E 's/.*successes="([0-9]+)".*/\1/')
echo "(${asserts} assertions passed; ${skipped:-0} skipped; full report in $out)"
echo "${passed} passed, ${failed} failed"
if [[ "$failed" != 0 || $rc -ne 0 ]]; then exit 1; fi
exit 0
