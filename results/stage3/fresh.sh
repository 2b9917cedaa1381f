#!/usr/bin/env bash
# The own-trunk Stage III row at both edge margins on clutter trials the project never committed
# (`sag testcases --seed`): a check that the 10 cm margin's effect is not a property of clear-10.
#   bash results/stage3/fresh.sh [SEED] [COUNT]     -> results/stage3/fresh-clear-10/{edge05,edge10}/
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
seed=${1:-71000} count=${2:-30}
out=results/stage3/fresh-clear-10
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
$SAG testcases --only clear-10 --seed "$seed" --count "$count" --out "$tmp" > /dev/null
mkdir -p "$out"; cp "$tmp/clear-10.jsonl" "$out/trials-seed$seed.jsonl"
for edge in 0.05 0.10; do  # stage2.sh's own-trunk Stage III row, at each margin, on these trials
  EDGE=$edge TRUNK=train OUT="$out/edge${edge#0.}" bash results/stage2/stage2.sh eval "$out/trials-seed$seed.jsonl"
done
$SAG eval compare "edge10=$out/edge10/clear-sag-sag-trials-seed$seed.json" "edge05=$out/edge05/clear-sag-sag-trials-seed$seed.json" \
  --out "$out/fisher.md" > /dev/null
echo "$out/fisher.md"
