#!/usr/bin/env bash
# Test-time views for the greedy push (`sag eval --push-views`, lab/evaluation/views.py): the push
# Q-maps of the mirror image and of states moved by half a Q cell, mapped back and averaged.
#   bash results/stage1/experiments/views/views.sh dev      # sag.pt with each view set, the 50 development trials
#   bash results/stage1/experiments/views/views.sh eval     # sag.pt with the mirror image, the 200 committed trials
#   bash results/stage1/experiments/views/views.sh fisher   # each against sag.pt alone on the same trials
# No training: the checkpoints are the committed ones.
set -euo pipefail
cd "$(dirname "$0")/../../../.."
SAG=${SAG:-sag}
here=results/stage1/experiments/views
s0=results/stage1/sag.pt
dev=(--trials-file actors/testcases/singulation-dev-6.jsonl)
ev() { local out=$1; shift; $SAG eval singulation --workers "${WORKERS:-2}" --resume --push-mask inside --out "$out" "$@"; }
case "${1:?dev, eval or fisher}" in
  dev)
    ev $here/dev-none --policy sag --checkpoint $s0 "${dev[@]}"
    for v in ${VIEWS:-flip shift flip-shift}; do
      ev $here/dev-$v --policy sag --checkpoint $s0 --push-views "$v" "${dev[@]}"
    done
    ;;
  eval)  # sag.pt with the mirror image on the 200 committed trials (the ensembles: ../ensemble/ensemble.sh all flip)
    ev results/singulation/toy/sag-stage1-flip --policy sag --checkpoint $s0 --push-views flip
    ;;
  fisher)
    cmp() {  # A=row B=row OUT: one-sided Fisher tests per p, when both rows exist
      [ -f "${1#*=}" ] && [ -f "${2#*=}" ] || return 0
      $SAG eval compare "$1" "$2" --out "$3" > /dev/null; echo "$3"
    }
    for v in flip shift flip-shift; do
      cmp "$v=$here/dev-$v/singulation-sag.json" "none=$here/dev-none/singulation-sag.json" $here/fisher-dev-$v.md
    done
    j() { echo "$1/$2/singulation-${3:-sag}.json"; }
    for set in toy fresh-toy; do
      r=results/singulation/$set
      h="heuristic=$(j $r heuristic heuristic)"
      cmp "flip=$(j $r sag-stage1-flip)" "sag.pt=$(j $r sag-stage1)" $here/fisher-$set-flip-sag.md
      cmp "flip=$(j $r sag-stage1-flip)" "$h" $here/fisher-$set-flip-heuristic.md
      for e in $r/sag-ens[0-9]*-flip; do
        [ -d "$e" ] || continue
        n=$(basename "$e"); n=${n#sag-}; n=${n%-flip}
        cmp "$n-flip=$(j $r sag-$n-flip)" "flip=$(j $r sag-stage1-flip)" $here/fisher-$set-$n-flip-flip.md
        cmp "$n-flip=$(j $r sag-$n-flip)" "$n=$(j $r sag-$n)" $here/fisher-$set-$n-flip-$n.md
        cmp "$n-flip=$(j $r sag-$n-flip)" "sag.pt=$(j $r sag-stage1)" $here/fisher-$set-$n-flip-sag.md
        cmp "$n-flip=$(j $r sag-$n-flip)" "$h" $here/fisher-$set-$n-flip-heuristic.md
      done
    done
    ;;
  *) echo "views.sh: dev, eval or fisher, not $1" >&2; exit 2 ;;
esac
