#!/bin/bash
# Farm workers as a Slurm job array (docs/farm.md):
#   sbatch --array=0-39 ops/slurm/facture-workers.sbatch
# Each array task runs one worker with the task's cores.  Slurm sends
# SIGTERM 120 s before the time limit (--signal), the worker hands its job
# back and exits; a job cut off later loses nothing (its lease expires).
#SBATCH --job-name=facture-worker
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=08:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --requeue
#SBATCH --output=facture-worker-%A_%a.log
set -euo pipefail
COORDINATOR=${COORDINATOR:-tcp://coord.lab:5570}
KEYDIR=${KEYDIR:-$HOME/.facture}
NAME=slurm-${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}-${SLURM_ARRAY_TASK_ID:-0}
# One key pair per array (allow-list it once): $KEYDIR/slurm-worker.key.
# Each task still gets its own name; add one allow-list line per name, or
# give every task the key's name with --name and --slots instead.
exec srun --cpu-bind=cores facture-worker \
  --coordinator "$COORDINATOR" \
  --key "$KEYDIR/slurm-worker.key" --server-key "$KEYDIR/coordinator.pub" \
  --name "$NAME" --threads "$SLURM_CPUS_PER_TASK" \
  --work "${TMPDIR:-/tmp}/facture-$NAME" --cache-mb 8000
