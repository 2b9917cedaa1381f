#!/usr/bin/env bash
# sag.pt, its second run and the scripted heuristic on singulation trials the project never
# committed (`sag testcases --seed`): is the committed trials' figure a property of those trials?
#   bash results/singulation/fresh.sh [SEED] [COUNT]     -> results/singulation/fresh-toy/
# (seed 300000 by default: the committed trials use seeds 0-199, the development trials 900000-900049)
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
seed=${1:-300000} count=${2:-200}
out=results/singulation/fresh-toy
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
$SAG testcases --only singulation-6 --seed "$seed" --count "$count" --out "$tmp" > /dev/null
mkdir -p "$out"; cp "$tmp/singulation-6.jsonl" "$out/trials-seed$seed.jsonl"
ev() { local name=$1; shift; $SAG eval singulation --workers 2 --resume --trials-file "$out/trials-seed$seed.jsonl" --out "$out/$name" "$@"; }
ev heuristic --policy heuristic
ev sag-stage1 --policy sag --checkpoint results/stage1/sag.pt --push-mask inside
ev sag-stage1-seed1 --policy sag --checkpoint results/stage1/experiments/seed1/seed1.pt --push-mask inside
for other in heuristic=heuristic/singulation-heuristic sag-stage1-seed1=sag-stage1-seed1/singulation-sag; do
  $SAG eval compare "sag-stage1=$out/sag-stage1/singulation-sag.json" "${other%%=*}=$out/${other#*=}.json" \
    --out "$out/fisher-${other%%=*}.md" > /dev/null
done
ls "$out"/fisher-*.md
