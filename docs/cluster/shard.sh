#!/usr/bin/env bash
# One shard of a wbumi suite: the task of a Slurm job array or of a Kubernetes Indexed Job.
#
# The slice K comes from the engine: SLURM_ARRAY_TASK_ID (an array of 1-N), or
# JOB_COMPLETION_INDEX (an Indexed Job, 0 to N-1), or SHARD_INDEX (1-N, by hand).
# Settings (environment):
#   WBUMI_SUITE        suite name or file (default: paper)
#   WBUMI_SHARDS       N, the number of slices (required)
#   WBUMI_RESULTS      shared folder that receives shard-K-of-N/ (required)
#   WBUMI_BENCH_ARGS   more `wbumi bench` arguments, the same for every shard (e.g. --rollouts 20)
#   WBUMI_THREADS      threads per shard (default: all the task's cores)
#   WBUMI_BIN          the wbumi binary (default: wbumi on PATH)
# A task that is restarted (requeued, its pod rescheduled) finds its journal and continues it.
set -euo pipefail
: "${WBUMI_SHARDS:?set WBUMI_SHARDS to the number of slices}"
: "${WBUMI_RESULTS:?set WBUMI_RESULTS to the shared results folder}"
if [ -n "${SLURM_ARRAY_TASK_ID:-}" ]; then
  k="$SLURM_ARRAY_TASK_ID"
elif [ -n "${JOB_COMPLETION_INDEX:-}" ]; then
  k=$((JOB_COMPLETION_INDEX + 1))
elif [ -n "${SHARD_INDEX:-}" ]; then
  k="$SHARD_INDEX"
else
  echo "shard.sh: no slice index (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX or SHARD_INDEX)" >&2
  exit 2
fi
wbumi="${WBUMI_BIN:-wbumi}"
out="$WBUMI_RESULTS/shard-$k-of-$WBUMI_SHARDS"
if [ -f "$out/journal.jsonl" ]; then
  exec "$wbumi" bench --resume "$out" --threads "${WBUMI_THREADS:-0}"
fi
# shellcheck disable=SC2086 # WBUMI_BENCH_ARGS is a list of arguments
exec "$wbumi" bench --suite "${WBUMI_SUITE:-paper}" --shard "$k/$WBUMI_SHARDS" --out "$out" \
  --threads "${WBUMI_THREADS:-0}" ${WBUMI_BENCH_ARGS:-}
