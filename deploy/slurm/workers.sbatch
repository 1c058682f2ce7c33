#!/bin/bash
# A Slurm array of workers: each task runs one worker on its allocation until the coordinator
# has no work left.   sbatch --array=0-63 deploy/slurm/workers.sbatch coordinator-host:50051
#SBATCH --job-name=h2r-worker
#SBATCH --cpus-per-task=8
#SBATCH --mem=4G
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@600
set -euo pipefail
COORDINATOR=${1:?usage: sbatch --array=0-N workers.sbatch HOST:PORT}
exec h2r worker --coordinator "$COORDINATOR" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --token-file "${H2R_TOKEN_FILE:-$HOME/.h2r/token}" --exit-when-drained \
    --scratch "${TMPDIR:-/tmp}/h2r-$SLURM_JOB_ID-$SLURM_ARRAY_TASK_ID"
