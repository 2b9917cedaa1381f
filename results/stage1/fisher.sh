#!/usr/bin/env bash
# results/stage1/fisher.md: one-sided Fisher tests of sag.pt (`sag-stage1`) on the committed trials
# against the heuristic, the random floors and the checkpoint it replaced (git e5360f6):
#   bash results/stage1/fisher.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
R=results/singulation
prev=$(mktemp -d); trap 'rm -rf "$prev"' EXIT
out=results/stage1/fisher.md
{
  echo "# Fisher tests of results/stage1/sag.pt (\`sag-stage1\`) on the committed trials"
  echo
  echo "Made by \`bash results/stage1/fisher.sh\` (one-sided Fisher exact tests on the same trials);"
  echo "\`previous\` is the checkpoint this one replaced (\`git show e5360f6:results/stage1/sag.pt\`)."
  for set in toy novel; do
    git show "e5360f6:$R/$set/sag-stage1/singulation-sag.json" > "$prev/$set.json"
    echo; echo "## $set"
    for other in heuristic/singulation-heuristic random-inside/singulation-random random/singulation-random previous; do
      name=${other%%/*}
      file=$R/$set/$other.json; [ "$other" = previous ] && file=$prev/$set.json
      echo; echo "### against $name"; echo
      $SAG eval compare "sag-stage1=$R/$set/sag-stage1/singulation-sag.json" "$name=$file"
    done
  done
} > "$out"
echo "$out"
