#!/usr/bin/env bash
# Runs the benchmarks built in BUILD/bench (see bench/README.md) and prints their tables.
#   scripts/run-bench.sh [BUILD]        (make bench runs it with $(BUILD), default build)
# render_bench is run with the VTK comparison (bench/vtk_render.py on a Python that can import
# vtk, under xvfb-run when there is no X display) and writes BUILD/bench/render_bench.json.
# Any other executable in BUILD/bench is run as it is. The exit status is non-zero only when one
# of our own benchmarks fails; VTK missing or failing is reported in the table, not as a failure.
# Environment: PYTHON (a Python with vtk and numpy), VTK_TIMEOUT (seconds, default 300).
set -u
build=${1:-build}
root=$(cd "$(dirname "$0")/.." && pwd)
bench_dir=$build/bench
if [[ ! -x $bench_dir/render_bench ]]; then
  echo "run-bench: $bench_dir/render_bench is missing; build it with: make BUILD=$build $bench_dir/render_bench" >&2
  exit 1
fi

# The Python for VTK: the first that imports vtk and numpy. Debian's python3-vtk9 is for
# /usr/bin/python3, which a pyenv or venv python3 on PATH would hide.
python=""
for cand in ${PYTHON:-} /usr/bin/python3 python3; do
  if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import vtk, numpy' >/dev/null 2>&1; then
    python=$cand
    break
  fi
done
vtk_args=()
if [[ -z $python ]]; then
  # Let the script say what is missing, with the Python that was found.
  for cand in ${PYTHON:-} /usr/bin/python3 python3; do
    if command -v "$cand" >/dev/null 2>&1; then python=$cand; break; fi
  done
fi
if [[ -z $python ]]; then
  vtk_args=(--vtk-unavailable "no python3 found for bench/vtk_render.py")
else
  vtk_cmd="$(printf '%q %q' "$python" "$root/bench/vtk_render.py")"
  # VTK's X render window aborts without a display, even off screen.
  if [[ -z ${DISPLAY:-} ]] && command -v xvfb-run >/dev/null 2>&1; then
    vtk_cmd="xvfb-run -a -s '-screen 0 1280x1024x24' $vtk_cmd"
  fi
  if command -v timeout >/dev/null 2>&1; then
    vtk_cmd="timeout ${VTK_TIMEOUT:-300} $vtk_cmd"
  fi
  vtk_args=(--vtk-command "$vtk_cmd")
fi

commit=$(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)
echo "run-bench: commit $commit, $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)," \
  "$(date -u +%Y-%m-%dT%H:%MZ)"
rc=0
"$bench_dir/render_bench" --json "$bench_dir/render_bench.json" "${vtk_args[@]}" || rc=1
for b in "$bench_dir"/*; do
  [[ -f $b && -x $b && $(basename "$b") != render_bench ]] || continue
  echo
  echo "run-bench: $b"
  "$b" || rc=1
done
if [[ $rc -ne 0 ]]; then echo "run-bench: a benchmark failed (see above)" >&2; fi
exit $rc
