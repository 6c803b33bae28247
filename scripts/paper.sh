#!/usr/bin/env bash
# make paper: the paper reproduced as a report anyone can regenerate: doc/paper.md and its images
# and charts under doc/paper/. Figures 1-4 re-rendered on real render servers from ../shared/data
# (the Shepp-Logan phantom when it is absent, said so in the report), the timing table's shape
# measured here (servers x cell size on loopback; 10 Mbit and 1 Gbit through scripts/net-bench.sh
# as root) with bench/model_bench's model for 4-64 servers, and the RLE-of-zeros claim measured.
#   scripts/paper.sh [--quick] [--help]
# Environment: SHASTRA (default ./shastra), SHASTRA_DATA (default ../shared/data), PAPER_DIR
# (default doc), PAPER_FRAMES (frames per timing run, default 6).
set -euo pipefail

usage() {
  cat <<'EOF'
usage: scripts/paper.sh [--quick] [--help]

Writes doc/paper.md with doc/paper/*.png: the paper's Figures 1-4 re-rendered on two render
servers, the frame time against servers and cell size (measured for 1 and 2 servers, at 10 Mbit
and 1 Gbit as root, the model beyond), and RLE of zeros against zstd on the real scans and the
phantom. Takes a few minutes; prints its progress.

  --quick   smaller images and volumes, fewer runs (a smoke test of the whole report)
  --help    show this help
EOF
}

quick=0
for arg in "$@"; do
  case $arg in
    --quick) quick=1 ;;
    --help|-h) usage; exit 0 ;;
    *) echo "paper: unknown argument '$arg'" >&2; usage >&2; exit 2 ;;
  esac
done

root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
shastra=${SHASTRA:-./shastra}
data=${SHASTRA_DATA:-../shared/data}
doc=${PAPER_DIR:-doc}
img=$doc/paper
md=$doc/paper.md
frames=${PAPER_FRAMES:-6}
size=512x512
[[ $quick == 1 ]] && { size=192x192; frames=3; }
mkdir -p "$img"
work=$(mktemp -d "${TMPDIR:-/tmp}/shastra-paper-XXXXXX")
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

steps=7
step=0
progress() { step=$((step + 1)); echo "paper: [$step/$steps] $*" >&2; }
command -v gnuplot >/dev/null 2>&1 || { echo "paper: gnuplot is missing: run scripts/deps.sh --paper" >&2; exit 1; }
[[ -x $shastra ]] || { echo "paper: $shastra is missing; build it first (make)" >&2; exit 1; }

# A fresh render server on loopback; its HOST:PORT in $addr once it is listening.
addr=""
start_renderd() {
  local name=$1
  "$shastra" renderd --listen 127.0.0.1:0 --threads 1 >"$work/$name.out" 2>"$work/$name.log" &
  pids+=($!)
  local i
  for i in $(seq 300); do
    if grep -q "listening on" "$work/$name.out" 2>/dev/null; then
      addr=$(sed -n 's/.*listening on //p' "$work/$name.out")
      return 0
    fi
    sleep 0.1  # polling the readiness line the server prints
  done
  echo "paper: renderd $name did not start: $(cat "$work/$name.log")" >&2
  exit 1
}
stop_servers() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  pids=()
}

# ---- the data ----------------------------------------------------------------------------------
progress "data"
if [[ -f $data/CThead.nhdr && -f $data/InVesalius_Cranium.nhdr ]]; then
  real=1
  skull=$data/CThead.nhdr
  head=$data/InVesalius_Cranium.nhdr
  skull_view=(--roll 180 --elevation 10)  # CThead's z runs from the top of the head down
  head_view=(--azimuth 180 --elevation 10)
  data_note="Real CT from \`$data\`: CThead (256×256×113, the paper's skull is 512×512×113) and InVesalius' cranium (256×256×108, for the paper's 512×512×109 head)."
else
  real=0
  "$shastra" phantom --kind shepp-logan --size 256x256x113 --type u16 -o "$work/phantom.nrrd" >/dev/null
  skull=$work/phantom.nrrd
  head=$work/phantom.nrrd
  skull_view=(--elevation 10)
  head_view=(--elevation 10)
  data_note="**\`$data\` is absent (a fresh clone), so every figure uses the Shepp–Logan phantom (256×256×113) instead of the real scans.** Get the scans and run \`make paper\` again for the real figures."
fi
phantom=$work/shepp.nrrd
"$shastra" phantom --kind shepp-logan --size 256x256x113 --type u16 -o "$phantom" >/dev/null

# Skin at three transparency levels over opaque bone (Figure 4).
for level in 1 2 3; do
  alpha=$(awk -v l=$level 'BEGIN { split("0.015 0.05 0.16", a, " "); print a[l] }')
  cat >"$work/skin$level.tf" <<EOF
# skin at alpha $alpha over opaque bone
units hu
opacity -1024 0
opacity -600 0
opacity -400 $alpha
opacity -100 $alpha
opacity 150 $alpha
opacity 300 0.5
opacity 600 1
color -1024 0.9 0.6 0.5
color 150 0.95 0.7 0.6
color 300 0.95 0.9 0.8
color 3000 1 1 1
EOF
done

# ---- Figures 1-4 on two render servers -----------------------------------------------------------
progress "figures 1-4 on two render servers ($size)"
start_renderd fig-a
servers=$addr
start_renderd fig-b
servers+=,$addr
same_count=0
figure_count=0
overlay=()
figure() {  # figure OUT.png FILE ARGS...: rendered on the servers (with ${overlay[@]}) and locally, compared
  local out=$1 file=$2
  shift 2
  "$shastra" render "$file" -o "$img/$out" --size "$size" --servers "$servers" "$@" "${overlay[@]}" >"$work/$out.txt" 2>&1 ||
    { cat "$work/$out.txt" >&2; exit 1; }
  "$shastra" render "$file" -o "$work/local-$out" --size "$size" "$@" >/dev/null 2>&1
  figure_count=$((figure_count + 1))
  if cmp -s "$img/$out" "$work/local-$out"; then same_count=$((same_count + 1)); fi
  echo "paper:   $out: $(sed -n 's/^wrote [^ ]* //p' "$work/$out.txt" | head -1)" >&2
}
figure fig1-skull.png "$skull" --tf ct-bone "${skull_view[@]}"
figure fig2-cutaway.png "$head" --tf ct-skin-bone "${head_view[@]}" --cutaway box:50%,0%,40%,100%,50%,100%
overlay=(--show-partition "$img/fig3-partition-cells.png")
figure fig3-partition.png "$skull" --tf ct-skin-bone "${skull_view[@]}" --partition adaptive:32,512
overlay=()
for level in 1 2 3; do
  figure "fig4-skin$level-front.png" "$skull" --tf "$work/skin$level.tf" "${skull_view[@]}"
done
figure fig4-skin2-back.png "$skull" --tf "$work/skin2.tf" "${skull_view[@]}" --azimuth 180
stop_servers

# ---- frame time against servers and cell size, measured here on loopback -------------------------
progress "frame time: 1 and 2 servers x cell sizes, $frames frames each, loopback"
partitions=(equal:32 equal:64 equal:128 'adaptive:64,1024')
[[ $quick == 1 ]] && partitions=(equal:64 'adaptive:64,1024')
timing_csv=$work/timing.csv
echo "servers,partition,first_ms,later_ms,first_mb,later_mb" >"$timing_csv"
run_timed() {  # run_timed LABEL ARGS...: "max_ms median_ms first_mb later_mb" of one run
  local txt=$work/run.txt
  "$shastra" render "$skull" -o "$work/t-%02d.png" --size "$size" --frames "$frames" --rotate 3 \
    --tf ct-skin-bone "${skull_view[@]}" "$@" >"$txt" 2>&1 || { cat "$txt" >&2; exit 1; }
  # "frames: 6  median 134.9 ms  min 103.6 ms  max 501.3 ms; MB sent: first frame 19.193, later median 1.514 ..."
  awk '/^frames:/ {
         for (i = 1; i <= NF; i++) {
           if ($i == "median" && med == "") med = $(i + 1)
           if ($i == "max") mx = $(i + 1)
           if ($i == "frame" && $(i - 1) == "first") fm = $(i + 1)
           if ($i == "median" && $(i - 1) == "later") lm = $(i + 1)
         }
       }
       END { sub(/,$/, "", fm); print mx + 0, med + 0, fm + 0, lm + 0 }' "$txt"
}
read -r local_first local_later _ _ < <(run_timed --threads 2)
for n in 1 2; do
  for part in "${partitions[@]}"; do
    list=""
    for i in $(seq "$n"); do
      start_renderd "t$n-$i"
      list+="${list:+,}$addr"
    done
    read -r first later fmb lmb < <(run_timed --servers "$list" --partition "$part")
    echo "$n,${part//,/;},$first,$later,$fmb,$lmb" >>"$timing_csv"  # adaptive:MIN;MAX: one field
    echo "paper:   $n server(s), $part: slowest frame $first ms, median $later ms" >&2
    stop_servers
  done
done

# ---- 10 Mbit and 1 Gbit links (root: network namespaces) ---------------------------------------
progress "10 Mbit and 1 Gbit links (scripts/net-bench.sh)"
net_csv=$work/net.csv
net_note=""
net_args=()
[[ $quick == 1 ]] && net_args=(--quick)
if NET_BENCH_CSV=$net_csv NET_BENCH_SIZE=256x256x113 NET_BENCH_FRAMES=$frames SHASTRA=$shastra \
    scripts/net-bench.sh "${net_args[@]}" >"$work/net.txt" 2>&1; then
  if grep -q "skipped" "$work/net.txt"; then net_note=$(grep -m1 skipped "$work/net.txt"); fi
else
  net_note="net-bench failed: $(tail -3 "$work/net.txt" | tr '\n' ' ')"
fi
[[ -f $net_csv ]] || net_note=${net_note:-"net-bench wrote no figures"}

# ---- the model past this machine ---------------------------------------------------------------
progress "the model for 4-64 servers (bench/model_bench)"
model_txt=$work/model.txt
model_args=(--no-net --no-freddy)
[[ $quick == 1 ]] && model_args=(--quick --no-net)
[[ -x build/bench/model_bench ]] || make --no-print-directory build/bench/model_bench >/dev/null
model_status=0
build/bench/model_bench "${model_args[@]}" >"$model_txt" 2>&1 || model_status=$?
model_table=$(awk '/^frame time by render servers/ { on = 1 } on && /^where the curves flatten/ { exit } on' "$model_txt")
model_off=$(grep -c "MODEL OFF" "$model_txt" || true)

# ---- RLE of zeros against zstd ------------------------------------------------------------------
progress "RLE of zeros and zstd on the scans and the phantom"
rle_rows=""
start_renderd rle
a=$addr
for entry in "CThead:$data/CThead.nhdr" "InVesalius cranium:$data/InVesalius_Cranium.nhdr" "Shepp–Logan phantom:$phantom"; do
  label=${entry%%:*}
  file=${entry#*:}
  [[ -f $file ]] || continue
  zeros=$("$shastra" info "$file" | sed -n 's/^zeros: *//p')
  low=$("$shastra" info "$file" | awk '/^histogram:/ { h = 1; next } h && NF >= 4 { print $4; exit }')
  total=$("$shastra" info "$file" | sed -n 's/^dims:.*(\([0-9]*\) voxels)/\1/p')
  ratio() {  # the coder's ratio on the wire for one frame's cells (exact footprints, no cache)
    "$shastra" render "$file" -o "$work/rle.png" --size 256x256 --servers "$a" --no-cache --codec "$1" 2>&1 |
      sed -n "s/.*of voxels, $1 \([0-9.]*\):1.*/\1/p"
  }
  r_rle=$(ratio rle0)
  r_zstd=$(ratio zstd)
  first_bin=$(awk -v l="$low" -v t="$total" 'BEGIN { if (t > 0) printf "%.0f%%", 100 * l / t }')
  rle_rows+="| $label | $zeros | $first_bin | ${r_rle}:1 | ${r_zstd}:1 |"$'\n'
done
stop_servers

# ---- charts ---------------------------------------------------------------------------------------
progress "charts and doc/paper.md"
# Measured (1, 2 servers) per cell size, and the model's curve (first and later frames, loopback).
for part in "${partitions[@]}"; do
  tag=${part//[:,]/-}
  awk -F, -v p="${part//,/;}" 'NR > 1 && $2 == p { print $1, $3 / 1000, $4 / 1000 }' "$timing_csv" >"$work/measured-$tag.dat"
done
# "skull 512x512x113        loopback  first s     0.667    0.476 ...": the values from field 6 on.
awk '/loopback +first s/ { for (i = 6; i <= NF; i++) f[i] = $i }
     /loopback +later s/ { for (i = 6; i <= NF; i++) l[i] = $i }
     END { n = 1; for (i = 6; i <= 12; i++) { if (i in f) print n, f[i], l[i]; n *= 2 } }' "$model_txt" |
  head -7 >"$work/model.dat" || true
{
  echo "set terminal png size 1000,560"
  echo "set output '$img/chart-servers.png'"
  echo "set logscale x 2; set xrange [0.8:80]; set xlabel 'render servers'; set ylabel 'seconds per frame'"
  echo "set key top right box opaque font ',9'; set grid"
  echo "set title 'Frame time against render servers: measured here (1, 2), MODEL beyond (black and grey)'"
  printf "plot "
  sep=""
  for part in "${partitions[@]}"; do
    tag=${part//[:,]/-}
    printf "%s'%s' using 1:2 with linespoints lw 2 title 'measured, frame 0, %s'" "$sep" "$work/measured-$tag.dat" "$part"
    sep=", "
    printf "%s'%s' using 1:3 with linespoints dt 2 title 'measured, median frame, %s'" "$sep" "$work/measured-$tag.dat" "$part"
  done
  if [[ -s $work/model.dat ]]; then
    printf "%s'%s' using 1:2 with linespoints lc rgb 'black' dt 3 title 'MODEL, frame 0 (512x512x113 phantom, equal:64)'" "$sep" "$work/model.dat"
    printf "%s'%s' using 1:3 with linespoints lc rgb 'grey' dt 3 title 'MODEL, later frames'" ", " "$work/model.dat"
  fi
  echo
} >"$work/servers.gp"
gnuplot "$work/servers.gp" 2>"$work/gnuplot.err" || { cat "$work/gnuplot.err" >&2; exit 1; }
if [[ -f $net_csv ]]; then
  # "adaptive:64,1024" is quoted in the CSV: its comma becomes ';' so that fields split on ','.
  sed 's/"\([a-z]*:[0-9]*\),\([0-9]*\)"/\1;\2/; s/"//g' "$net_csv" >"$work/net-plain.csv"
  {
    echo "set terminal png size 900,520"
    echo "set output '$img/chart-links.png'"
    echo "set style data histograms; set style fill solid 0.8; set logscale y; set ylabel 'seconds'"
    echo "set key outside right; set grid y"
    echo "set title 'At 10 Mbit and 1 Gbit (network namespaces, tbf): equal:64 cells, block cache on'"
    echo "plot '-' using 2:xtic(1) title '1 server', '-' using 2 title '2 servers'"
    for n in 1 2; do
      awk -F, -v n=$n 'NR > 1 && $2 == n && $3 == "equal:64" && $4 == "on" {
        printf "\"%s first\" %.3f\n\"%s later\" %.3f\n", $1, $5 / 1000, $1, $6 / 1000 }' "$work/net-plain.csv"
      echo e
    done
  } >"$work/links.gp"
  gnuplot "$work/links.gp" 2>>"$work/gnuplot.err" || net_note="${net_note} (the link chart could not be drawn)"
fi

# ---- the report -----------------------------------------------------------------------------------
rev=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
cpu=$(awk -F: '/model name/ { print $2; exit }' /proc/cpuinfo | sed 's/^ *//')
cores=$(nproc)
speedup() { awk -v a="$1" -v b="$2" 'BEGIN { if (b > 0) printf "%.2f×", a / b; else print "–" }'; }
first1=$(awk -F, '$1 == 1 && $2 == "equal:64" { print $3 }' "$timing_csv")
first2=$(awk -F, '$1 == 2 && $2 == "equal:64" { print $3 }' "$timing_csv")
later1=$(awk -F, '$1 == 1 && $2 == "equal:64" { print $4 }' "$timing_csv")
later2=$(awk -F, '$1 == 2 && $2 == "equal:64" { print $4 }' "$timing_csv")
{
  echo "# SHASTRA's paper, reproduced"
  echo
  echo "Regenerate with \`make paper\` (commit \`$rev\`, $(date -u '+%Y-%m-%d %H:%M UTC'), $cores × $cpu)."
  echo "$data_note"
  echo
  echo "Every figure was rendered on two render servers (\`shastra renderd --threads 1\` on loopback) and"
  echo "again locally: **$same_count of $figure_count are byte-identical to the local render**."
  echo
  echo "## Figure 1 — skull"
  echo
  echo "> *Paper: \"Figure 1: Distributed Rendering of a 512 by 512 by 113 volume of a skull\".*"
  echo
  echo "![Figure 1](paper/fig1-skull.png)"
  echo
  echo "\`shastra render SKULL --tf ct-bone --servers A,B\`: bone opaque, everything below ~150 HU clear."
  echo
  echo "## Figure 2 — a cut-away head"
  echo
  echo "> *Paper: \"Figure 2: Distributed Rendering of a 512 by 512 by 109 volume of a Human Head Cutaway\".*"
  echo
  echo "![Figure 2](paper/fig2-cutaway.png)"
  echo
  echo "Skin over bone (\`--tf ct-skin-bone\`) with a box cut away (\`--cutaway box:50%,0%,40%,100%,50%,100%\`)."
  echo
  echo "## Figure 3 — the image partition"
  echo
  echo "> *Paper: \"Figure 3: Image Space Partitioning for Distributed Rendering of a 512 by 512 by 920 Human Cadaver\".*"
  echo
  echo "![Figure 3](paper/fig3-partition-cells.png)"
  echo
  echo "Adaptive cells (\`--partition adaptive:32,512\`: each cell's data between 32 and 512 KB, the"
  echo "paper's repeated subdivision), drawn over the image and tinted by the server that rendered"
  echo "each (\`--show-partition\`). The image itself: [fig3-partition.png](paper/fig3-partition.png)."
  echo
  echo "## Figure 4 — skin at several transparency levels over bone"
  echo
  echo "> *Paper: \"Figure 4: Distributed Rendering of a 512 by 512 by 920 Human cadaver with Different Levels of Skin Transparency\".*"
  echo
  echo "| skin α 0.015 | α 0.05 | α 0.16 | α 0.05, from behind |"
  echo "|---|---|---|---|"
  echo "| ![](paper/fig4-skin1-front.png) | ![](paper/fig4-skin2-front.png) | ![](paper/fig4-skin3-front.png) | ![](paper/fig4-skin2-back.png) |"
  echo
  echo "The paper's Freddy (512×512×920 MRI of a cadaver) is not public; the same transfer functions"
  echo "on the skull stand in. The 460 MB size is timed by the model below and by bench/dist_bench."
  echo
  echo "## Timing: frame time against servers and cell size"
  echo
  echo "The paper (§5, 1994: an SGI Indigo client, Sun IPX servers, 10 Mbit Ethernet, seconds until"
  echo "the image was there, NFS access included):"
  echo
  echo "| data set | 1 (Indigo) | 2 servers | 4 servers | speed-up 2 | speed-up 4 |"
  echo "|---|---:|---:|---:|---:|---:|"
  echo "| skull 512×512×113 | 255 s | 195 s | 165 s | $(speedup 255 195) | $(speedup 255 165) |"
  echo "| head 512×512×109 | 330 s | 300 s | 260 s | $(speedup 330 300) | $(speedup 330 260) |"
  echo "| Freddy 512×512×920 | 2340 s | 1640 s | 1390 s | $(speedup 2340 1640) | $(speedup 2340 1390) |"
  echo
  echo "### Measured here: loopback, fresh servers each run"
  echo
  echo "The skull at $size, skin over bone, $frames frames turning 3°; \`renderd --threads 1\` per server"
  echo "(on this $cores-core machine the servers and the client share the cores). *Slowest frame* is"
  echo "frame 0, when the servers start empty and are sent the volume's blocks; *median* is a turning"
  echo "frame with the blocks cached. Local (\`--threads 2\`, no servers): slowest $local_first ms,"
  echo "median $local_later ms."
  echo
  echo "| servers | cells | slowest frame ms | median frame ms | MB sent, frame 0 | MB sent, later (median) |"
  echo "|---:|---|---:|---:|---:|---:|"
  awk -F, 'NR > 1 { printf "| %s | %s | %.1f | %.1f | %.2f | %.3f |\n", $1, $2, $3, $4, $5, $6 }' "$timing_csv"
  echo
  echo "Speed-up from a second server with \`equal:64\` cells: frame 0 $(speedup "$first1" "$first2"),"
  echo "later frames $(speedup "$later1" "$later2") (the paper's, from its Indigo to 2 servers: $(speedup 255 195))."
  echo
  echo "![frame time against servers](paper/chart-servers.png)"
  echo
  echo "### At 10 Mbit and 1 Gbit"
  echo
  if [[ -f $net_csv ]]; then
    echo "Each render server in a network namespace of its own behind a veth shaped with tc tbf"
    echo "(scripts/net-bench.sh, 256×256×113 phantom${net_note:+; $net_note}):"
    echo
    echo "| link | servers | cells | block cache | first frame ms | later median ms | MB first | MB later |"
    echo "|---|---:|---|---|---:|---:|---:|---:|"
    awk -F, 'NR > 1 { printf "| %s | %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7, $8 }' "$work/net-plain.csv"
    [[ -s $img/chart-links.png ]] && { echo; echo "![first frame at 10 Mbit and 1 Gbit](paper/chart-links.png)"; }
  else
    echo "Not measured in this run: $net_note. As root it runs scripts/net-bench.sh (network"
    echo "namespaces, veth pairs and tc tbf at 10 Mbit and 1 Gbit)."
  fi
  echo
  echo "### Past this machine: the MODEL for 4 to 64 servers"
  echo
  echo "**Columns marked \`*\` are a model, not a measurement**: bench/model_bench simulates the"
  echo "coordinator frame after frame from costs profiled here (bench/README.md, model_bench)."
  echo "It checks itself against the real 1- and 2-server runs first; in this run"
  if [[ $model_off -gt 0 ]]; then
    echo "**$model_off of its validation runs were more than 15% off** (this machine's speed moves"
    echo "with other work on it), so read its figures as shapes, not values."
  else
    echo "every validation run was within 15%."
  fi
  echo
  echo '```'
  if [[ -n $model_table ]]; then echo "$model_table"; else echo "(model_bench gave no table: exit $model_status)"; fi
  echo '```'
  echo
  echo "What the shapes say: the paper's near-linear gains came from computation a hundred times"
  echo "slower than now (255 s for a frame that takes well under a second here). Today a frame 0 on"
  echo "a 10 Mbit link is the link's (every server fetches its own copy of the blocks its cells"
  echo "share), and turning frames are set by the client's serial work and by cells that move"
  echo "between servers; the model's \"where the curves flatten\" lines say which, per case."
  echo
  echo "## RLE of zeros against zstd"
  echo
  echo "> *Paper (§3): \"run-length encoding only the zeroes in the stream of input data values ... in"
  echo "> practice with this method we have realized compression ratios of 4:1 to 10:1.\"*"
  echo
  echo "One frame's cells sent with their exact footprints (\`--no-cache\`), as the paper did:"
  echo
  echo "| data | voxels exactly 0 | voxels in the lowest histogram bin | rle0 | zstd |"
  echo "|---|---:|---:|---:|---:|"
  printf "%s" "$rle_rows"
  echo
  if [[ $real == 0 ]]; then
    echo "(Only the phantom here: \`$data\` is absent, so the real scans' rows are missing; with them"
    echo "rle0 gives about 1.0:1.)"
    echo
  fi
  echo "Why RLE of zeros fails on real CT: **air is not zero**. A scanner's air is noise around its"
  echo "lowest value (CThead stores 0 … 3272 and most of its air lies in the lowest bin without being"
  echo "exactly 0), so runs of zeros are short or absent and the coder adds its run markers. A"
  echo "synthetic phantom with exact-zero air compresses as the paper says. zstd, which models the"
  echo "bytes instead of one value, gives the ratio shown on both; it is \`--codec zstd\`, and the"
  echo "block cache (the default) sends each block once and names it by hash afterwards."
} >"$md"
echo "paper: wrote $md and $img/ ($(ls "$img" | wc -l) files)" >&2
