#!/usr/bin/env bash
# Stage III, the whole SaG policy, against VPG and the grasp-only rows on the committed clutter
# trials (issue #22 point 4), VPG's metrics (`sag eval clear`: completion, grasp success, action
# efficiency), 6 and 10 of VPG's blocks, the RG2:
#   bash results/stage3/compare.sh        # after stage2.sh eval and downstream.sh eval vpg-push-grasp
# Rows it evaluates here (the others are read from their folders):
#   sag-grasp-only/  SaG's Stage II network grasping only (no pushes): its GraspNet alone in clutter
#   heuristic/       the scripted singulator and scripted grasp under Stage III's rule (a yardstick)
# and writes fisher.md: one-sided Fisher exact tests of each SaG row, results/stage3/sag/ and every
# other folder stage2.sh eval wrote (results/stage3/sag-*/: sag-trunk/ of `TRUNK=train`, -maskrcnn
# of `MASKS=initial`, -maskrcnn-vpg of `MASKS=vpg`, -ens3 of `ENS=3`, -edge10 of `EDGE=0.10`), against VPG push + grasp
# (results/grasp/downstream/vpg-push-grasp/), the grasp-only VPG row (results/grasp/downstream/vpg/),
# the UOIS grasp-only row (the same initial Mask R-CNN's masks, results/grasp/downstream/uois/),
# SaG's GraspNet alone, (each row but sag itself) the frozen-trunk SaG row, and (a -maskrcnn,
# -maskrcnn-vpg or -edge10 row) the rows it varies, e.g. sag-trunk-edge10 against sag-trunk and
# sag-trunk-maskrcnn-vpg-edge10 against sag-trunk-edge10 and sag-trunk-maskrcnn-edge10.
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
out=results/stage3
scene=(--set env.layout=random --set env.object_set=vpg-blocks --set env.gripper=rg2)
for n in 6 10; do
  trials=(--trials-file "actors/testcases/clear-$n.jsonl")
  [ -f "$out/sag-grasp-only/clear-sag-grasp-only-clear-$n.json" ] ||
    $SAG eval clear --policy sag --checkpoint results/stage2/sag-stage2.pt --mode grasp-only --workers 2 \
      "${trials[@]}" "${scene[@]}" --out "$out/sag-grasp-only"
  [ -f "$out/heuristic/clear-heuristic-sag-clear-$n.json" ] ||
    $SAG eval clear --policy heuristic --mode sag --workers 2 "${trials[@]}" "${scene[@]}" --out "$out/heuristic"
done
tmp=$(mktemp -d)
{
  echo "# Stage III: SaG against VPG and grasp-only on the committed clutter trials"
  echo
  echo "Made by \`bash results/stage3/compare.sh\` (\`sag eval compare\`, one-sided Fisher exact tests)."
  for n in 6 10; do
    [ -f "$out/sag/clear-sag-sag-clear-$n.json" ] || { echo "compare.sh: missing $out/sag/clear-sag-sag-clear-$n.json" >&2; exit 1; }
    for sag_json in "$out"/sag/clear-sag-sag-clear-$n.json "$out"/sag-*/clear-sag-sag-clear-$n.json; do
      [ -f "$sag_json" ] || continue
      row=$(basename "$(dirname "$sag_json")")
      others=("vpg-push-grasp=results/grasp/downstream/vpg-push-grasp/clear-sag-vpg-clear-$n.json"
              "vpg-grasp-only=results/grasp/downstream/vpg/clear-sag-grasp-only-clear-$n.json"
              "uois-grasp-only=results/grasp/downstream/uois/clear-sag-grasp-only-clear-$n.json"
              "sag-grasp-only=$out/sag-grasp-only/clear-sag-grasp-only-clear-$n.json")
      [ "$row" = sag ] || others+=("sag=$out/sag/clear-sag-sag-clear-$n.json")
      vary=()  # the rows this one varies: the simulator's masks, the initial segmenter's, the 5 cm margin
      case "$row" in
        *-maskrcnn-vpg*) vary+=("${row/-maskrcnn-vpg/}" "${row/-maskrcnn-vpg/-maskrcnn}") ;;
        *-maskrcnn*) vary+=("${row/-maskrcnn/}") ;;
        *-ens3*) vary+=("${row/-ens3/}") ;;
      esac
      [ "${row%-edge10}" = "$row" ] || vary+=("${row%-edge10}")
      for base in "${vary[@]}"; do
        [ "$base" = sag ] || [ ! -d "$out/$base" ] || others+=("$base=$out/$base/clear-sag-sag-clear-$n.json")
      done
      for other in "${others[@]}"; do
        [ -f "${other#*=}" ] || { echo "compare.sh: missing ${other#*=}" >&2; exit 1; }
        $SAG eval compare "$row=$sag_json" "$other" --out "$tmp/t.md" > /dev/null
        echo
        echo "## clear-$n: $row against ${other%%=*}"
        echo
        sed -n '/^|/p' "$tmp/t.md"
      done
    done
  done
} > "$out/fisher.md"
rm -rf "$tmp"
echo "$out/fisher.md"
