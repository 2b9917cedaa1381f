#!/usr/bin/env bash
# Issue #22's check, run by the project on clutter it never committed (VPG's random drop of VPG's
# blocks, the RG2):
#   grasps  the random and scripted grasps of faithful-gripper/ on grasp streams of another seed
#           (random pixel anywhere, random pixel on an object mask, scripted; 6 and 10 blocks)
#   rows    the committed grasp-only checkpoints of downstream/ (ROWS, default every row that has
#           one), greedy, on fresh clear-6 and clear-10 trials (`sag testcases --seed`), with the
#           settings of `downstream.sh eval`
#   tests   one-sided Fisher tests: the scripted grasp against random on-mask; each row against VPG
# Results that exist are kept (rerun after an interruption).
#   bash results/grasp/fresh.sh [SEED] [COUNT] [ATTEMPTS]     -> results/grasp/fresh/
#   ROWS="vpg sag-10" bash results/grasp/fresh.sh ...         only these rows (VARIANT or VARIANT-TAG)
#   OUT=DIR bash results/grasp/fresh.sh ...                     write there instead
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
seed=${1:-74000} count=${2:-30} attempts=${3:-200}
out=${OUT:-results/grasp/fresh}
mkdir -p "$out/grasps"
scene=(--set env.layout=random --set env.object_set=vpg-blocks --set env.gripper=rg2)

# The grasp streams: the faithful-gripper/ commands with another seed.
for n in 6 10; do
  for pg in "random none" "random components" "heuristic components"; do
    set -- $pg
    f=$out/grasps/rg2-$1-$2-$n-seed$seed.json
    [ -f "$f" ] || $SAG eval grasp --policy "$1" --segmenter "$2" --objects "$n" --attempts "$attempts" \
      --layout random --seed "$seed" --workers 2 --set env.gripper=rg2 --set env.object_set=vpg-blocks --json "$f"
  done
  $SAG eval compare "scripted=$out/grasps/rg2-heuristic-components-$n-seed$seed.json" \
    "random-on-mask=$out/grasps/rg2-random-components-$n-seed$seed.json" > "$out/grasps/fisher-$n.md"
done

# The trained rows on fresh clutter trials.
rows=${ROWS:-$(for d in results/grasp/downstream/*/; do r=$(basename "$d"); case $r in
  vpg | uois | sag | vpg-10 | uois-10 | sag-10) [ -f "$d/$r.pt" ] && echo "$r" ;; esac; done)}
for n in 6 10; do
  trials=$out/clear-$n-seed$((seed + 1000 * n)).jsonl
  [ -f "$trials" ] || {
    tmp=$(mktemp -d)
    $SAG testcases --only "clear-$n" --seed $((seed + 1000 * n)) --count "$count" --out "$tmp" > /dev/null
    mv "$tmp/clear-$n.jsonl" "$trials"; rm -rf "$tmp"
  }
  for row in $rows; do
    variant=${row%-*}; tag=; [ "$variant" = "$row" ] || tag=${row##*-}
    f=$out/$row/clear-sag-grasp-only-$(basename "$trials" .jsonl).json
    [ -f "$f" ] || TAG=$tag bash results/grasp/downstream.sh fresh "$variant" "$trials" "$out/$row"
  done
  for row in $rows; do
    [ "$row" = vpg ] && continue
    $SAG eval compare "vpg=$out/vpg/clear-sag-grasp-only-$(basename "$trials" .jsonl).json" \
      "$row=$out/$row/clear-sag-grasp-only-$(basename "$trials" .jsonl).json" > "$out/$row/fisher-vpg-clear-$n.md"
  done
done
ls "$out"
