#!/usr/bin/env bash
# What a Slurm job array runs: one shard of a campaign, into OUT/shard-<task id>.
#
#   sbatch --array=0-3 tools/slurm/campaign-shard.sh SUPERVISOR CAMPAIGN.toml OUT [ARGS...]
#
# Paths are absolute: sbatch runs a copy of this script from slurmd's spool, and the task's
# working directory is wherever sbatch was called. ARGS go to `supervisor campaign` (say
# `--runs 16 --duration-s 1`). The shard index and count come from SLURM_ARRAY_TASK_ID and
# SLURM_ARRAY_TASK_COUNT (`--shard /N`); afterwards
# `supervisor campaign merge OUT/shard-* --out OUT/merged` gives the one-machine campaign.csv.
#SBATCH --job-name=nafc-campaign
set -euo pipefail
if [ $# -lt 3 ]; then
    echo "usage: sbatch --array=0-N $0 SUPERVISOR CAMPAIGN.toml OUT [ARGS...]" >&2
    exit 2
fi
supervisor=$1
campaign=$2
out=$3
shift 3
: "${SLURM_ARRAY_TASK_ID:?not a task of a Slurm job array (run it with sbatch --array)}"
: "${SLURM_ARRAY_TASK_COUNT:?not a task of a Slurm job array (run it with sbatch --array)}"
exec "$supervisor" campaign "$campaign" "$@" \
    --shard "/$SLURM_ARRAY_TASK_COUNT" --out "$out/shard-$SLURM_ARRAY_TASK_ID"
