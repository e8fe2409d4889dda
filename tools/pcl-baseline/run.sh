#!/usr/bin/env bash
# Build the PCL baseline and time it on every PCD file of a directory (see README.md).
#
#   tools/pcl-baseline/run.sh FRAMES_DIR [--reps N] [--table-margin M]
#
# The build goes to $PCL_BASELINE_BUILD (default /tmp/jumble-pcl-baseline-build), outside the
# repository; the JSON lines go to $PCL_BASELINE_JSONL (default FRAMES_DIR/pcl-baseline.jsonl).
set -euo pipefail

if [[ $# -lt 1 || ! -d $1 ]]; then
  echo "usage: $0 FRAMES_DIR [--reps N] [--table-margin M]" >&2
  exit 2
fi
frames=$1
shift

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
build=${PCL_BASELINE_BUILD:-/tmp/jumble-pcl-baseline-build}
jsonl=${PCL_BASELINE_JSONL:-$frames/pcl-baseline.jsonl}

mkdir -p "$build"
# PCL's CMake config warns about optional io features; keep that in the log unless it fails.
if ! cmake -S "$here" -B "$build" -DCMAKE_BUILD_TYPE=Release >"$build/configure.log" 2>&1 ||
  ! cmake --build "$build" >"$build/build.log" 2>&1; then
  cat "$build/configure.log" "$build/build.log" 2>/dev/null >&2
  echo "$0: building the PCL baseline failed (is libpcl-dev installed? see README.md)" >&2
  exit 1
fi

shopt -s nullglob
files=("$frames"/*.pcd)
if [[ ${#files[@]} -eq 0 ]]; then
  echo "$0: no .pcd files in $frames" >&2
  exit 2
fi

echo "PCL $(pkg-config --modversion pcl_common 2>/dev/null || echo '(version unknown)'), $(nproc) cores, $(date -u +%Y-%m-%dT%H:%M:%SZ)"
"$build/region_growing" --jsonl "$jsonl" "$@" "${files[@]}"
echo "JSON lines: $jsonl"
