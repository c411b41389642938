#!/usr/bin/env bash
# A wbumi suite as a Slurm job array: one task per slice, then one merge job.
#
#   export WBUMI_SUITE=paper WBUMI_SHARDS=16 WBUMI_RESULTS=/shared/wbumi-paper
#   jid=$(sbatch --parsable --array=1-$WBUMI_SHARDS --export=ALL docs/cluster/slurm.sbatch)
#   sbatch --dependency=afterok:$jid --export=ALL,WBUMI_MERGE=1 docs/cluster/slurm.sbatch
#
# Every task runs the same image (the repository's Dockerfile, converted with
# `apptainer build wbumi.sif docker-daemon://wbumi:latest`), so the shards' provenance
# (commit, input hashes) agree and merge accepts them. A requeued task continues its journal.
#SBATCH --job-name=wbumi-suite
#SBATCH --cpus-per-task=4
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --requeue
#SBATCH --output=wbumi-%A_%a.log
set -euo pipefail
image="${WBUMI_IMAGE:-wbumi.sif}"
script=shard.sh
if [ -n "${WBUMI_MERGE:-}" ]; then script=merge.sh; fi
export WBUMI_THREADS="${WBUMI_THREADS:-${SLURM_CPUS_PER_TASK:-0}}"
exec apptainer exec --bind "$WBUMI_RESULTS" "$image" /opt/wbumi/docs/cluster/$script
