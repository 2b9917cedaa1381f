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
  # the oracle ran on the first trials only: the heuristic on those same trials, for its test
  o=$(ls "$R/$set"/oracle/singulation-*.json)
  python - "$h" "$o" "$R/$set/heuristic-on-oracle-trials.json" <<'PY'
import json, sys
from lab.evaluation.singulation import aggregate
h, o = (json.load(open(p)) for p in sys.argv[1:3])
n = o["summary"]["n"]
trials = [t for t in h["trials"] if t["index"] < n]
json.dump(dict(h, trials=trials, summary=aggregate(trials, h["max_pushes"]),
               note=f"the heuristic's first {n} trials (the oracle's)"), open(sys.argv[3], "w"), indent=1)
PY
  { echo "### oracle against the heuristic on the same $(python -c "import json,sys; print(json.load(open(sys.argv[1]))['summary']['n'])" "$o") trials"; echo
    $SAG eval compare "oracle=$o" "heuristic=$R/$set/heuristic-on-oracle-trials.json"; echo; } >> "$R/$set/fisher.md"
  for a in "${args[@]}"; do
    name=${a%%=*}
    [ "$name" = heuristic ] || [ "$name" = oracle ] && continue
    { echo "### $name against the heuristic"; echo; $SAG eval compare "$a" "heuristic=$h"; echo; } >> "$R/$set/fisher.md"
  done
done
