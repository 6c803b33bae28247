#!/usr/bin/env bash
# Installs every Debian package that SHASTRA's build and tests need, idempotently:
# each package is checked with dpkg -s; only when something is missing does it run
# `apt-get update` once and install the missing packages without recommends.
#   scripts/deps.sh          build + test dependencies
#   scripts/deps.sh --bench  also what `make bench` compares against (VTK, perf tools)
#   scripts/deps.sh --paper  also what `make paper` draws its charts with (gnuplot)
set -euo pipefail

packages=(
  build-essential pkg-config
  libboost-dev libboost-serialization-dev   # Asio, Boost.Serialization
  libtirpc-dev                              # XDR
  libmotif-dev libxt-dev libx11-dev libxext-dev  # GUI (Motif, Xt) and XS (Xlib)
  libosmesa6-dev                            # off-screen GL
  catch2                                    # tests (v2)
  libpng-dev zlib1g-dev                     # images, gzip
  libexpat1-dev liblz4-dev                  # VTK XML image data (.vti), its LZ4 compression
  libnifti2-dev libniftiio-dev              # NIfTI-1/2 (nifti2_io.h is in libniftiio-dev)
  libgdcm-dev                               # DICOM series
  libzstd-dev libssl-dev                    # codec, HMAC
  libpmix-dev openmpi-bin                   # kernels launched by mpiexec/srun find each other (PMIx)
  slurmctld slurmd slurm-client munge       # the one-node Slurm cluster of the launch tests
  xvfb xauth x11-apps                       # GUI tests
  clang libclang-rt-14-dev                  # make fuzz (libFuzzer)
)
if [[ "${1:-}" == "--bench" ]]; then
  packages+=(python3 python3-vtk9 python3-numpy valgrind)
fi
if [[ "${1:-}" == "--paper" ]]; then
  packages+=(gnuplot-nox iproute2)          # make paper: its charts; the netns links (as root)
fi

missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [[ ${#missing[@]} -eq 0 ]]; then
  exit 0
fi
echo "deps.sh: installing ${missing[*]}" >&2
sudo=""
if [[ $(id -u) -ne 0 ]]; then sudo="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -q
$sudo apt-get install -y -q --no-install-recommends "${missing[@]}"
