#!/usr/bin/env bash
# Issue #22's check, run by the project on clutter it never committed (VPG's random drop of VPG's
# blocks, the RG2):
#   grasps  the random and scripted grasps of faithful-gripper/ on grasp streams of another seed
#           (random pixel anywhere, random pixel on an object mask, scripted; 6 and 10 blocks)
#   rows    the committed grasp-only checkpoints of downstream/ (ROWS, default every row that has
#           one), greedy, on fresh clear-6 and clear-10 trials (`sag testcases --seed`), with the
#           settings of `downstream.sh eval`
#   tests   one-sided Fisher tests: the scripted grasp against random on-mask; each row against VPG
#           (and a row trained with 10 blocks also against VPG trained with 10)
# Results that exist are kept (rerun after an interruption); table.md gathers them.
#   bash results/grasp/fresh.sh [SEED] [COUNT] [ATTEMPTS]     -> results/grasp/fresh/
#   ROWS="vpg sag-10" bash results/grasp/fresh.sh ...         only these rows (VARIANT or VARIANT-TAG)
#   OUT=DIR bash results/grasp/fresh.sh ...                     write there instead
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
seed=${1:-74000} count=${2:-30} attempts=${3:-200}
out=${OUT:-results/grasp/fresh}
mkdir -p "$out/grasps"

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
result() { echo "$out/$1/clear-sag-grasp-only-$(basename "$trials" .jsonl).json"; }  # row $1 on $trials
for n in 6 10; do
  trials=$out/clear-$n-seed$((seed + 1000 * n)).jsonl
  [ -f "$trials" ] || {
    tmp=$(mktemp -d)
    $SAG testcases --only "clear-$n" --seed $((seed + 1000 * n)) --count "$count" --out "$tmp" > /dev/null
    mv "$tmp/clear-$n.jsonl" "$trials"; rm -rf "$tmp"
  }
  for row in $rows; do
    variant=${row%-*}; tag=; [ "$variant" = "$row" ] || tag=${row##*-}
    [ -f "$(result "$row")" ] || TAG=$tag bash results/grasp/downstream.sh fresh "$variant" "$trials" "$out/$row"
  done
  for row in $rows; do  # against VPG trained with the same number of blocks, and with 6
    refs=vpg; [ "$row" != vpg-10 ] && [ "${row%-10}" != "$row" ] && refs="vpg vpg-10"
    for ref in $refs; do
      [ "$row" = "$ref" ] || [ ! -f "$(result "$ref")" ] ||
        $SAG eval compare "$ref=$(result "$ref")" "$row=$(result "$row")" > "$out/$row/fisher-$ref-clear-$n.md"
    done
  done
done
python - "$out" $rows <<'PY' > "$out/table.md"  # every figure above in two tables
import json, sys
from pathlib import Path
out, rows = Path(sys.argv[1]), sys.argv[2:]
def pct(r):  # a result's rate (lab.evaluation.stats.rate) with its Wilson interval and counts
    lo, hi = r["ci95"]
    return f"{100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] ({r['k']}/{r['n']})"
print("| blocks | grasp | success (95 % Wilson) | double grasps | descent stopped |")
print("| --- | --- | --- | --- | --- |")
for f in sorted((out / "grasps").glob("rg2-*.json"), key=lambda f: (json.load(open(f))["objects"], f.name)):
    d = json.load(open(f))
    what = {"random-none": "random pixel anywhere", "random-components": "random pixel on an object mask",
            "heuristic-components": "scripted grasp"}[f"{d['policy']}-{d['segmenter']}"]
    print(f"| {d['objects']} | {what} | {pct(d['summary'])} | {d['doubles']} | {d['blocked']} |")
print()
print("| row | trials | completion | grasp success | action efficiency | objects lost |")
print("| --- | --- | --- | --- | --- | --- |")
for trials in sorted({f.name for f in out.glob("*/clear-sag-grasp-only-*.json")}, key=lambda n: int(n.split("-")[-2])):
    for row in rows:
        f = out / row / trials
        if f.exists():
            s = json.load(open(f))["summary"]
            print(f"| {row} | {trials.removeprefix('clear-sag-grasp-only-').removesuffix('.json')} | "
                  f"{pct(s['completion'])} | {pct(s['grasp_success'])} | {100 * s['action_efficiency']:.1f} % | "
                  f"{s['objects_lost']} |")
PY
ls "$out"
