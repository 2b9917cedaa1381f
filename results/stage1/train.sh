#!/usr/bin/env bash
# Train the Stage I policy of results/stage1/ (deploy/configs/cpu.yaml, 2 actors, 2 cores):
#   bash results/stage1/train.sh [SECONDS] [RUN_ID] [--set ...]   (default 6300 s, run id stage1)
# A run that stops early resumes from its own latest checkpoint when started again with the same
# RUN_ID (learner state, step and, through the learner's step, the exploration schedule). To go on
# from the committed checkpoint in a new run (replay starts empty):
#   bash results/stage1/train.sh 3600 stage1-more --set learner.init_from=results/stage1/sag.pt
# Then publish the last checkpoint as results/stage1/sag.pt:  bash results/stage1/train.sh publish RUN_ID
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
if [ "${1:-}" = publish ]; then
  run=runs/${2:-stage1}
  last=$(ls "$run"/checkpoints/ckpt-*.pt | tail -1)
  cp "$last" results/stage1/sag.pt
  (cd results/stage1 && sha256sum sag.pt | cut -d' ' -f1 > sag.pt.sha256)
  cp "$run"/config.yaml results/stage1/config.yaml
  echo "results/stage1/sag.pt <- $last"
  exit 0
fi
seconds=${1:-6300}; run_id=${2:-stage1}; shift $(( $# < 2 ? $# : 2 ))
$SAG up --config deploy/configs/cpu.yaml --run-id "$run_id" --actors 2 --labelers 0 --duration "$seconds" "$@"
