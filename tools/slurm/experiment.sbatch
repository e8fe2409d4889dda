#!/bin/bash
# One experiment split over a Slurm job array: array task K plays shard K/N of the scenes into
# its own directory, and `jumble experiment report` merges the directories afterwards.
#
#   sbatch --array=0-7 tools/slurm/experiment.sbatch            # 8 shards
#   jumble experiment report runs/search-shard-*                 # once all have finished
#
# Each task runs one system (five processes) at a time; ask for two cores per task so the
# planner's time budget is not shared with the sampler. Rerunning a failed task resumes it.
# Override the experiment with environment variables, e.g.
#   TASK=clearing SCENES=400 sbatch --array=0-3 tools/slurm/experiment.sbatch
#SBATCH --job-name=jumble-experiment
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --output=jumble-experiment-%A_%a.log

set -euo pipefail

: "${SLURM_ARRAY_TASK_ID:?submit with sbatch --array=0-(N-1)}"
: "${SLURM_ARRAY_TASK_COUNT:?submit with sbatch --array=0-(N-1)}"
JUMBLE=${JUMBLE:-jumble}
TASK=${TASK:-search}
METHODS=${METHODS:-best-segmentation,maximum-utility,pomdp,pomdp-hallucination}
SCENES=${SCENES:-200}
SEED=${SEED:-3}
OUT=${OUT:-runs/$TASK-shard}

# iceoryx2 needs /dev/shm on the node; every shard picks its own deployment names.
test -w /dev/shm || { echo "jumble needs a writable /dev/shm on $(hostname)" >&2; exit 1; }

exec "$JUMBLE" experiment \
    --task "$TASK" --methods "$METHODS" --scenes "$SCENES" --seed "$SEED" \
    --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
    --out "$OUT-$SLURM_ARRAY_TASK_ID"
