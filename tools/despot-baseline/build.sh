#!/usr/bin/env bash
# Build DESPOT's rock_sample example from a checkout of DESPOT's sources (see README.md).
#
#   tools/despot-baseline/build.sh DESPOT_DIR
#
# A plain g++ build of the library's core, solver and util sources and the example, into
# DESPOT_DIR/build and DESPOT_DIR/rock_sample (outside this repository). The POMDPX parser, the
# IPPC client and tinyxml are not compiled: only the IPPC evaluator uses them, rock_sample never
# creates it, and --gc-sections drops that code.
set -euo pipefail

if [[ $# -ne 1 || ! -d $1/include/despot ]]; then
  echo "usage: $0 DESPOT_DIR (a checkout with include/despot/ and examples/cpp_models/rock_sample/)" >&2
  exit 2
fi
cd "$1"
cxx=${CXX:-g++}
flags=(-O3 -std=c++11 -msse2 -mfpmath=sse -w -ffunction-sections -fdata-sections
  -I include -I examples/cpp_models/rock_sample/src)
sources=(
  src/core/{belief,globals,lower_bound,mdp,node,policy,pomdp,solver,upper_bound}.cpp
  src/{evaluator,random_streams,simple_tui}.cpp
  src/solver/{aems,despot,pomcp}.cpp
  src/util/{coord,dirichlet,exec_tracker,floor,gamma,logging,random,seeds,util}.cpp
  examples/cpp_models/rock_sample/src/base/base_rock_sample.cpp
  examples/cpp_models/rock_sample/src/rock_sample/{rock_sample,main}.cpp
)
mkdir -p build
objects=()
for s in "${sources[@]}"; do
  o=build/$(echo "$s" | tr '/' '_' | sed 's/\.cpp$/.o/')
  "$cxx" "${flags[@]}" -c "$s" -o "$o"
  objects+=("$o")
done
"$cxx" -O3 -Wl,--gc-sections "${objects[@]}" -o rock_sample
echo "built $PWD/rock_sample"
