#!/usr/bin/env bash
# Training with the mirror image (`learner.mirror_prob`, learner/loss.py `mirror_batch`): each sampled
# transition is trained as its mirror image with probability 0.5, the original's target kept. One run
# of sag.pt's recipe (the field recipe of ../ensemble/ensemble.sh train, the same steps), seed 4.
#   bash results/stage1/experiments/mirror/mirror.sh train   # the run (about 30-40 min on 2 cores)
#   bash results/stage1/experiments/mirror/mirror.sh dev     # it and each run of the recipe alone, with the
#                                                            # mirror view, on the 50 development trials
#   bash results/stage1/experiments/mirror/mirror.sh eval    # it with the mirror view, the 200 committed trials
#   bash results/stage1/experiments/mirror/mirror.sh fisher
set -euo pipefail
cd "$(dirname "$0")/../../../.."
SAG=${SAG:-sag}
here=results/stage1/experiments/mirror
ens=results/stage1/experiments/ensemble
dev=(--trials-file actors/testcases/singulation-dev-6.jsonl)
ev() { local out=$1; shift; $SAG eval singulation --workers "${WORKERS:-2}" --resume --push-mask inside --out "$out" "$@"; }
# the runs of the recipe without the mirror image, by name
declare -A runs=([s0]=results/stage1/sag.pt [s1]=results/stage1/experiments/seed1/seed1.pt [s2]=$ens/seed2.pt [s3]=$ens/seed3.pt)
case "${1:?train, dev, eval or fisher}" in
  train)
    run=stage1-mirror-s4
    bash results/stage1/train.sh 4500 $run --set net.q_upsample=centred --set net.push_lookahead=25 \
      --set learner.max_steps=1723 --set run.seed=4 --set learner.seed=4 --set learner.mirror_prob=0.5
    last=$(ls runs/$run/checkpoints/ckpt-*.pt | tail -1)
    cp "$last" $here/mirror.pt; (cd $here && sha256sum mirror.pt | cut -d' ' -f1 > mirror.pt.sha256)
    cp runs/$run/config.yaml $here/config.yaml
    cp runs/$run/history.jsonl $here/history.jsonl
    ;;
  dev)
    ev $here/dev-mirror-flip --policy sag --checkpoint $here/mirror.pt --push-views flip "${dev[@]}"
    for name in s1 s2 s3; do  # s0 (sag.pt): ../views/dev-flip
      ev $here/dev-$name-flip --policy sag --checkpoint "${runs[$name]}" --push-views flip "${dev[@]}"
    done
    ;;
  eval)
    ev results/singulation/toy/sag-mirror-flip --policy sag --checkpoint $here/mirror.pt --push-views flip
    ;;
  fisher)
    cmp() { [ -f "${1#*=}" ] && [ -f "${2#*=}" ] || return 0; $SAG eval compare "$1" "$2" --out "$3" > /dev/null; echo "$3"; }
    cmp "mirror=$here/dev-mirror-flip/singulation-sag.json" "s0=results/stage1/experiments/views/dev-flip/singulation-sag.json" $here/fisher-dev-s0.md
    for name in s1 s2 s3; do
      cmp "mirror=$here/dev-mirror-flip/singulation-sag.json" "$name=$here/dev-$name-flip/singulation-sag.json" $here/fisher-dev-$name.md
    done
    toy=results/singulation/toy
    cmp "mirror=$toy/sag-mirror-flip/singulation-sag.json" "sag.pt=$toy/sag-stage1-flip/singulation-sag.json" $here/fisher-toy-sag.md
    cmp "mirror=$toy/sag-mirror-flip/singulation-sag.json" "heuristic=$toy/heuristic/singulation-heuristic.json" $here/fisher-toy-heuristic.md
    ;;
  *) echo "mirror.sh: train, dev, eval or fisher, not $1" >&2; exit 2 ;;
esac
