#!/usr/bin/env bash
# Stage III on clutter trials the project never committed (`sag testcases --seed`): the own-trunk row
# at both edge margins (is the 10 cm margin's effect a property of clear-10?), the same row with the
# Mask R-CNN's masks (`MASKS=vpg`: does the learned segmenter hold on other scenes?) and VPG
# push+grasp (`results/grasp/downstream/vpg-push-grasp/`), all on the same trials; rows whose
# output exists are kept (rerun after an interruption).
#   bash results/stage3/fresh.sh [SEED] [COUNT]
#     -> results/stage3/fresh-clear-10/{edge05,edge10,edge10-maskrcnn-vpg,vpg-push-grasp}/, fisher*.md
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
seed=${1:-71000} count=${2:-30}
out=results/stage3/fresh-clear-10
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
$SAG testcases --only clear-10 --seed "$seed" --count "$count" --out "$tmp" > /dev/null
mkdir -p "$out"; cp "$tmp/clear-10.jsonl" "$out/trials-seed$seed.jsonl"
trials=$out/trials-seed$seed.jsonl
row() { echo "$out/$1/clear-sag-$2-trials-seed$seed.json"; }
for edge in 0.05 0.10; do  # stage2.sh's own-trunk Stage III row, at each margin, on these trials
  [ -f "$(row "edge${edge#0.}" sag)" ] || EDGE=$edge TRUNK=train OUT="$out/edge${edge#0.}" bash results/stage2/stage2.sh eval "$trials"
done
[ -f "$(row edge10-maskrcnn-vpg sag)" ] ||
  MASKS=vpg EDGE=0.10 TRUNK=train OUT="$out/edge10-maskrcnn-vpg" bash results/stage2/stage2.sh eval "$trials"
[ -f "$(row vpg-push-grasp vpg)" ] ||  # downstream.sh eval's settings for this row, on these trials
  $SAG eval clear --policy sag --checkpoint results/grasp/downstream/vpg-push-grasp/vpg-push-grasp.pt --mode vpg \
    --workers 2 --trials-file "$trials" --set env.layout=random --set env.object_set=vpg-blocks --set env.gripper=rg2 \
    --set env.segmenter=none --set env.primitive_choice=policy --set env.push_reward=vpg --out "$out/vpg-push-grasp"
$SAG eval compare "edge10=$(row edge10 sag)" "edge05=$(row edge05 sag)" --out "$out/fisher.md" > /dev/null
$SAG eval compare "edge10=$(row edge10 sag)" "edge10-maskrcnn-vpg=$(row edge10-maskrcnn-vpg sag)" \
  --out "$out/fisher-masks.md" > /dev/null
for r in edge10 edge10-maskrcnn-vpg; do
  $SAG eval compare "vpg-push-grasp=$(row vpg-push-grasp vpg)" "$r=$(row $r sag)" --out "$out/fisher-vpg-$r.md" > /dev/null
done
ls "$out"/fisher*.md
