#!/usr/bin/env bash
# One-at-a-time sweep of PPGI's graph settings on a benchmark, one `jumble pomdp` run per
# setting, each writing NAME.json (and its progress to NAME.err) into OUT. Runs whose JSON is
# already there are skipped, so an interrupted sweep picks up where it stopped.
#
#   tools/ppgi-sweep/sweep.sh BIN OUT PROBLEM BUDGET_MS EPISODES SEED [FLAG ...]
#
# FLAGs are passed to every run (the base the settings are changed from, e.g. `--skip-root
# --action-value cross-fit`). SETTINGS (environment) replaces the default list; each entry is
# `name:--flag=value`, e.g. `width2:--width=2`; `base:` is the run without a change. Every
# run uses --threads 2 (one episode per core): run nothing else beside it, the budgets are wall
# time.
set -euo pipefail
if [ $# -lt 6 ]; then
  awk 'NR > 1 && !/^#/ { exit } NR > 1 { print }' "$0" >&2
  exit 2
fi
bin=$1 out=$2 problem=$3 budget=$4 episodes=$5 seed=$6
shift 6
[ -x "$bin" ] || { echo "sweep.sh: $bin is not an executable" >&2; exit 2; }
default_settings="base: width2:--width=2 width8:--width=8 depth6:--depth=6 depth24:--depth=24
  particles50:--graph-particles=50 particles800:--graph-particles=800
  samples6:--samples-per-node=6 samples24:--samples-per-node=24 leaf10:--leaf-rollout-steps=10"
mkdir -p "$out"
for entry in ${SETTINGS:-$default_settings}; do
  name=${entry%%:*}
  change=${entry#*:}
  json="$out/$name.json"
  if [ -s "$json" ]; then
    echo "$name: $json exists, skipped" >&2
    continue
  fi
  started=$(date +%s)
  # shellcheck disable=SC2086 # an empty change (the base) must expand to no argument
  if ! "$bin" pomdp --problem "$problem" --solver ppgi --budget-ms "$budget" \
    --episodes "$episodes" --seed "$seed" --threads 2 --json "$@" $change \
    > "$json.partial" 2> "$out/$name.err"; then
    echo "sweep.sh: the $name run failed; its messages are in $out/$name.err" >&2
    tail -n 3 "$out/$name.err" >&2
    exit 1
  fi
  mv "$json.partial" "$json"
  echo "$name: $(( $(date +%s) - started )) s" >&2
done
