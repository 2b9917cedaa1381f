#!/usr/bin/env bash
# The combined tables, plots and Fisher tests of results/singulation/ from the JSON results
# that reproduce.sh wrote:   bash results/singulation/summarize.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
R=results/singulation
for set in toy novel; do
  args=()
  for d in "$R/$set"/*/; do
    name=$(basename "$d")
    for j in "$d"singulation-*.json; do [ -f "$j" ] && args+=("$name=$j"); done
  done
  $SAG eval plot --results "${args[@]}" --out "$R/$set/policies.png" --table "$R/$set/table.md" > /dev/null
  h=$(ls "$R/$set"/heuristic/singulation-*.json)
  : > "$R/$set/fisher.md"
  # the oracle ran on the first trials only: `sag eval compare` tests it on those trials alone
  o=$(ls "$R/$set"/oracle/singulation-*.json)
  { echo "### oracle against the heuristic"; echo
    $SAG eval compare "oracle=$o" "heuristic=$h"; echo; } >> "$R/$set/fisher.md"
  for a in "${args[@]}"; do
    name=${a%%=*}
    [ "$name" = heuristic ] || [ "$name" = oracle ] && continue
    { echo "### $name against the heuristic"; echo; $SAG eval compare "$a" "heuristic=$h"; echo; } >> "$R/$set/fisher.md"
  done
done
