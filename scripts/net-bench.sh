#!/usr/bin/env bash
# net-bench: time per frame of the distributed renderer against link bandwidth, number of render
# servers, image cell size and the block cache (see bench/README.md, section net-bench).
#   scripts/net-bench.sh [--quick] [--help]
# Needs root: every render server runs in its own network namespace, linked to the client's
# namespace by a veth pair shaped on both ends with tc tbf. Without root, or when namespaces or
# tbf do not work here, it prints "skipped: ..." and exits 0.
# Environment: NET_BENCH_SIZE (phantom WxHxD, default 256x256x113; the paper's is 512x512x113),
# NET_BENCH_FRAMES (frames per run, default 5), NET_BENCH_RUN_TIMEOUT (seconds per run, default
# 180), NET_BENCH_CSV (default build/bench/net-bench.csv), SHASTRA (default ./shastra).
set -u

usage() {
  cat <<'EOF'
usage: scripts/net-bench.sh [--quick] [--help]

Renders a phantom on 1 and 2 render servers (shastra renderd, each in its own network namespace
behind a tc tbf shaped veth link) at 10mbit and 1gbit, for equal:32, equal:64, equal:128 and
adaptive:64,1024 cells, with the block cache on and off; a fresh renderd serves every run. Prints
a table and writes it as CSV.

  --quick   smoke test: 1gbit and 10mbit, 2 servers, equal:64, cache on/off, 3 frames, 128x128x64
  --help    show this help

Environment: NET_BENCH_SIZE (default 256x256x113), NET_BENCH_FRAMES (default 5),
NET_BENCH_RUN_TIMEOUT (seconds, default 180), NET_BENCH_CSV (default build/bench/net-bench.csv),
SHASTRA (the binary, default ./shastra).
EOF
}

rates=(10mbit 1gbit) server_counts=(1 2) partitions=(equal:32 equal:64 equal:128 'adaptive:64,1024')
caches=(on off) size_default=256x256x113 frames_default=5
for arg in "$@"; do
  case $arg in
    --quick) rates=(1gbit 10mbit) server_counts=(2) partitions=(equal:64)
             size_default=128x128x64 frames_default=3 ;;
    --help|-h) usage; exit 0 ;;
    *) echo "net-bench: unknown argument '$arg'" >&2; usage >&2; exit 2 ;;
  esac
done
size=${NET_BENCH_SIZE:-$size_default}
frames=${NET_BENCH_FRAMES:-$frames_default}
run_timeout=${NET_BENCH_RUN_TIMEOUT:-180}
csv=${NET_BENCH_CSV:-}
[[ -z $csv || $csv == /* ]] || csv=$PWD/$csv
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root" || exit 1
csv=${csv:-$root/build/bench/net-bench.csv}
shastra=${SHASTRA:-./shastra}

skip() { echo "net-bench: skipped: $*"; exit 0; }
[[ $(id -u) -eq 0 ]] || skip "needs root for network namespaces, veth and tc (run it with sudo)"
for cmd in ip tc timeout; do
  command -v "$cmd" >/dev/null 2>&1 || skip "'$cmd' is not installed"
done
if [[ ! -x $shastra ]]; then
  echo "net-bench: $shastra is missing; build it first (make)" >&2
  exit 1
fi

ns_c=shb-c-$$ ns_s=(unused shb-s1-$$ shb-s2-$$)
made_ns=() pids=()
tmp=$(mktemp -d "${TMPDIR:-/tmp}/net-bench.XXXXXX") || exit 1
stop_servers() {
  local p
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null; done
  pids=()
}
# shellcheck disable=SC2317  # run by the trap
cleanup() {
  local ns p
  stop_servers
  for ns in "${made_ns[@]}"; do
    # Anything of ours still in the namespace (it would outlive the namespace).
    for p in $(ip netns pids "$ns" 2>/dev/null); do kill "$p" 2>/dev/null; done
    ip netns delete "$ns" 2>/dev/null  # takes the veth ends inside it along
  done
  rm -rf "$tmp"
}
trap cleanup EXIT
trap 'echo "net-bench: interrupted" >&2; exit 130' INT TERM HUP

# Namespaces and links: server N at 10.77.N.2, the client's end at 10.77.N.1.
for ns in "$ns_c" "${ns_s[1]}" "${ns_s[2]}"; do
  ip netns add "$ns" 2>"$tmp/err" || skip "'ip netns add $ns' failed: $(cat "$tmp/err")"
  made_ns+=("$ns")
  ip -n "$ns" link set lo up
done
for n in 1 2; do
  vc=shb$$c$n vs=shb$$s$n
  if ! { ip link add "$vc" netns "$ns_c" type veth peer name "$vs" netns "${ns_s[n]}" &&
         ip -n "$ns_c" addr add "10.77.$n.1/24" dev "$vc" && ip -n "$ns_c" link set "$vc" up &&
         ip -n "${ns_s[n]}" addr add "10.77.$n.2/24" dev "$vs" && ip -n "${ns_s[n]}" link set "$vs" up
       } 2>"$tmp/err"; then
    skip "could not set up veth link $n: $(cat "$tmp/err")"
  fi
done

# Shape both ends of both links: tc VERB (add the first time, replace later) at RATE.
shape() {
  local verb=$1 rate=$2 n
  for n in 1 2; do
    ip netns exec "$ns_c" tc qdisc "$verb" dev "shb$$c$n" root tbf rate "$rate" burst 32kbit latency 50ms &&
      ip netns exec "${ns_s[n]}" tc qdisc "$verb" dev "shb$$s$n" root tbf rate "$rate" burst 32kbit latency 50ms ||
      return 1
  done
}
shape add "${rates[0]}" 2>"$tmp/err" || skip "tc tbf does not work here: $(cat "$tmp/err")"

# Starts a fresh renderd in server namespace N; appends its address to $list.
start_server() {
  local n=$1 out=$tmp/renderd-$1.out line="" i
  : >"$out"
  ip netns exec "${ns_s[n]}" "$shastra" renderd --listen "10.77.$n.2:0" --threads 1 --insecure \
    >"$out" 2>>"$tmp/renderd-$n.log" &
  pids+=($!)
  for ((i = 0; i < 200; i++)); do  # wait for the readiness line, at most 20 s
    line=$(sed -n 's/^renderd listening on //p' "$out")
    [[ -n $line ]] && break
    kill -0 "${pids[-1]}" 2>/dev/null || break
    sleep 0.1
  done
  if [[ -z $line ]]; then
    echo "net-bench: renderd in ${ns_s[n]} did not get ready; its log:" >&2
    cat "$tmp/renderd-$n.log" >&2
    return 1
  fi
  list+=${list:+,}$line
}

# first ms, later median ms, first MB, later median MB from the render's per-frame lines.
parse() {
  awk '
    function median(a, k,   i, j, t) {
      if (k == 0) return "-"
      for (i = 2; i <= k; i++) for (j = i; j > 1 && a[j-1] > a[j]; j--) { t = a[j]; a[j] = a[j-1]; a[j-1] = t }
      return k % 2 ? a[(k+1)/2] : (a[k/2] + a[k/2+1]) / 2
    }
    $1 == "frame" && $2 ~ /^[0-9]+:$/ && $4 == "ms," {
      mb = "-"; back = "-"
      for (i = 5; i + 2 <= NF; i++) if ($(i+1) == "MB") { if ($(i+2) ~ /^sent/) mb = $i; else if ($(i+2) ~ /^back/) back = $i }
      if ($2 == "0:") { fms = $3; fmb = mb } else { ms[++k] = $3 + 0; mbs[k] = mb + 0; backs[k] = back + 0 }
    }
    END {
      if (fms == "") { print "failed - - - -"; exit }
      lms = median(ms, k); lmb = median(mbs, k); lbk = median(backs, k)
      printf "%s %s %s %s %s\n", fms, (lms == "-" ? lms : sprintf("%.1f", lms)), fmb,
        (lmb == "-" ? lmb : sprintf("%.3f", lmb)), (lbk == "-" ? lbk : sprintf("%.3f", lbk))
    }' "$1"
}

"$shastra" phantom --size "$size" --type u16 -o "$tmp/phantom.nrrd" >"$tmp/phantom.log" 2>&1 || {
  echo "net-bench: phantom generation failed:" >&2; cat "$tmp/phantom.log" >&2; exit 1; }
mkdir -p "$(dirname "$csv")" || exit 1
echo "rate,servers,partition,cache,first_ms,later_median_ms,first_mb,later_median_mb,later_median_mb_back" >"$csv"

commit=$(git describe --always --dirty 2>/dev/null || echo unknown)
echo "net-bench: commit $commit, $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)," \
  "$(date -u +%Y-%m-%dT%H:%MZ); phantom $size, $frames frames, 512x512 image, tbf burst 32kbit latency 50ms"
fmt='%-7s %7s  %-17s %-5s %10s %10s %9s %9s %9s\n'
# shellcheck disable=SC2059  # the format is ours
printf "$fmt" rate servers partition cache "first ms" "later ms" "first MB" "later MB" "back MB"
rc=0 first_rate=1
for rate in "${rates[@]}"; do
  if ((first_rate == 0)); then
    shape replace "$rate" 2>"$tmp/err" || { echo "net-bench: tc failed at $rate: $(cat "$tmp/err")" >&2; exit 1; }
  fi
  first_rate=0
  for servers in "${server_counts[@]}"; do
    for part in "${partitions[@]}"; do
      for cache in "${caches[@]}"; do
        list="" ok=1
        for ((n = 1; n <= servers; n++)); do start_server "$n" || ok=0; done
        log=$tmp/render.log
        : >"$log"
        if ((ok)); then
          cache_arg=()
          [[ $cache == off ]] && cache_arg=(--no-cache)
          timeout --foreground "$run_timeout" ip netns exec "$ns_c" "$shastra" render "$tmp/phantom.nrrd" \
            -o "$tmp/out-%d.png" --size 512x512 --servers "$list" --partition "$part" \
            --frames "$frames" --rotate 3 --stats "${cache_arg[@]}" --codec rle0 --timeout 600000 \
            >"$log" 2>&1
          st=$?
          if ((st == 124)); then read -r f1 f2 f3 f4 f5 <<<"timeout - - - -"
          else
            read -r f1 f2 f3 f4 f5 < <(parse "$log")
            ((st == 0)) || f1=failed
          fi
        else
          f1=failed f2=- f3=- f4=- f5=-
        fi
        stop_servers
        if [[ $f1 == failed ]]; then
          rc=1
          echo "net-bench: run failed ($rate, $servers servers, $part, cache $cache); its output:" >&2
          tail -n 20 "$log" >&2 2>/dev/null
        fi
        # shellcheck disable=SC2059
        printf "$fmt" "$rate" "$servers" "$part" "$cache" "$f1" "$f2" "$f3" "$f4" "$f5"
        echo "$rate,$servers,\"$part\",$cache,$f1,$f2,$f3,$f4,$f5" >>"$csv"
      done
    done
  done
done
echo "net-bench: CSV in $csv"
exit $rc
