#!/bin/sh
# Makes the README's screenshots of POLY's windows again, into doc/ (or DIR), under Xvfb:
#   scripts/screenshots.sh [DIR]
# Uses ../shared/data/CThead.nhdr when it is there, else a generated Shepp-Logan phantom. Starts
# two render servers and a session manager on 127.0.0.1 and two GUIs on one virtual display,
# and stops them all at the end. Needs ./shastra (make) and xvfb-run (scripts/deps.sh).
set -eu
cd "$(dirname "$0")/.."
out=$(realpath -m "${1:-doc}")
mkdir -p "$out"
[ -x ./shastra ] || make shastra
S=$(realpath ./shastra)
T=$(mktemp -d)
# The daemons' pids go to a file: start() runs in a subshell ($(...)), whose variables are lost.
cleanup() {
  [ -f "$T/pids" ] && while read -r p; do kill "$p" 2>/dev/null || true; done <"$T/pids"
  rm -rf "$T"
}
trap cleanup EXIT INT TERM

vol=$(realpath -m ../shared/data/CThead.nhdr)
# CThead: z 0 is the top of the head and row 0 the nose, so the camera rolls 180 degrees.
camera="view head azimuth -35
view head roll 180
view head elevation -10"
if [ ! -f "$vol" ]; then
  "$S" phantom --size 128x128x96 -o "$T/head.nrrd" >/dev/null
  vol=$T/head.nrrd
  camera="view head azimuth 30
view head elevation 15"
fi

# A daemon in the background; prints the address of its readiness line ("... listening on A").
start() {
  log=$T/$1.$$.$(date +%N).log
  "$S" "$@" >"$log" 2>&1 &
  echo $! >>"$T/pids"
  n=0
  until grep -q "listening on" "$log" 2>/dev/null; do
    n=$((n + 1))
    [ $n -lt 400 ] || { echo "screenshots: $1 did not start:" >&2; cat "$log" >&2; exit 1; }
    sleep 0.05
  done
  sed -n 's/.*listening on \([0-9.:]*\).*/\1/p' "$log" | head -n 1
}
r1=$(start renderd --listen 127.0.0.1:0 --threads 1)
r2=$(start renderd --listen 127.0.0.1:0 --threads 1)
manager=$(start session --listen 127.0.0.1:0 --state "$T/session.state")

x() { xvfb-run -a -s "-screen 0 1600x1200x24" "$@"; }

# One GUI: the main screens.
cat >"$T/main" <<EOF
load head $vol
$camera
tf head preset ct-skin
cutaway head add box:50%,-1,-1,101%,50%,101%
screenshot $out/poly-main.png window
opacity head 1000:0;1150:0.05:#c86440;1400:0.1:#f0c8a0;1800:0.85:#fffaf0
tfcolor 1 #d05030
screenshot $out/poly-tf-editor.png window
screenshot $out/poly-colour.png colour
opacity head preset
render-dialog where servers $r1,$r2 cells equal:64 codec zstd apply
overlay on
screenshot $out/poly-cells.png window
screenshot $out/poly-render-options.png render
overlay off
render-dialog where local apply
mode head iso
window controls
slider iso 35
screenshot $out/poly-iso.png window
mode head slice
choose axis y
slider slice 45
slider window 60
slider level 35
screenshot $out/poly-slice.png window
screenshot $out/poly-controls.png controls
quit
EOF
x "$S" poly --script "$T/main" --user ana >"$T/main.out" 2>&1 || { cat "$T/main.out" >&2; exit 1; }

# Two GUIs in one session: ana leads, bo asks to join and looks from his own angle.
cat >"$T/ana" <<EOF
load head $vol
$camera
tf head preset ct-bone
collab create $manager
session mode unregulated
wait asks bo
answer yes
say welcome, bo
wait say bo
pointer 300 200
wait viewpos bo
screenshot $out/poly-session.png window
window collab
screenshot $out/poly-collab.png collab
wait left bo
quit
EOF
cat >"$T/bo" <<EOF
collab request $manager
wait joined bo
privacy camera private
view head azimuth 40
say hello from the side
wait pointer ana
screenshot $out/poly-session-bo.png window
quit
EOF
export S T
x sh -c '"$S" poly --script "$T/ana" --user ana --position +0+0 >"$T/ana.out" 2>&1 &
  n=0; until grep -q created "$T/ana.out" 2>/dev/null; do n=$((n+1)); [ $n -lt 600 ] || { echo "screenshots: ana never created the session" >&2; exit 1; }; sleep 0.05; done
  "$S" poly --script "$T/bo" --user bo --position +700+0 >"$T/bo.out" 2>&1; wait' ||
  { cat "$T/ana.out" "$T/bo.out" >&2; exit 1; }
grep -q "ok wrote $out/poly-collab.png" "$T/ana.out" || { cat "$T/ana.out" "$T/bo.out" >&2; exit 1; }
echo "wrote $(ls "$out"/poly-*.png | wc -l) screenshots to $out"
