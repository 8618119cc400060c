#!/usr/bin/env bash
# The bring-your-own-policy path end to end (docs/plugins.md, section 8): train a policy over
# a distribution's train split, check it as a solver, run it beside two planners.
#   examples/bring-your-own-policy/run.sh OUT [TRAIN_SECONDS]
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
OUT="${1:?usage: run.sh OUT [TRAIN_SECONDS]}"
SECS="${2:-10}"
PY="${PYTHON:-python}"
AOI="$PY -m aoibench"
$PY "$HERE/train.py" --seconds "$SECS" --out "$OUT"
$AOI generate --distribution "$HERE/small.yaml" --split test --out "$OUT/test"
$AOI check byo-ppo "$OUT"/test/*.yaml --solver-file "$HERE/byo_policy.py" \
    --option byo-ppo.checkpoint="$OUT/policy.zip"
$AOI run "$OUT"/test/*.yaml --solvers greedy-max-age,tour --solver-file "$HERE/byo_policy.py" \
    --option byo-ppo.checkpoint="$OUT/policy.zip" --time-limit 5 --out "$OUT/results"
