#!/usr/bin/env bash
# Joins the N shards of a suite (docs/cluster/shard.sh) into WBUMI_RESULTS/merged/, whose
# summary.json and rollouts.csv equal a one-process run's; refuses a missing, doubled or
# foreign slice. Settings: WBUMI_SHARDS, WBUMI_RESULTS and WBUMI_BIN as for shard.sh;
# WBUMI_BASELINE, a summary.json to gate the result against (optional).
set -euo pipefail
: "${WBUMI_SHARDS:?set WBUMI_SHARDS to the number of slices}"
: "${WBUMI_RESULTS:?set WBUMI_RESULTS to the shared results folder}"
wbumi="${WBUMI_BIN:-wbumi}"
shards=()
for k in $(seq 1 "$WBUMI_SHARDS"); do
  shards+=("$WBUMI_RESULTS/shard-$k-of-$WBUMI_SHARDS")
done
exec "$wbumi" merge "${shards[@]}" --out "$WBUMI_RESULTS/merged" \
  ${WBUMI_BASELINE:+--baseline "$WBUMI_BASELINE"}
