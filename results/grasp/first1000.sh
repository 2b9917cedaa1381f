#!/usr/bin/env bash
# The paper's downstream experiment (Table "ablation2", issue #22 point 2) read as the paper
# words it: grasp-only policies "trained from scratch for 1000 epochs", scored on "the last 1000
# attempts", i.e. (one attempt per epoch, as VPG's loop executes one action per iteration) all
# of a run's attempts, the learning included. Each row is several runs with other seeds,
# because one run's first 1,000 attempts swing by far more than their Wilson interval.
# Every run is results/grasp/downstream.sh's recipe (VPG's clutter, the RG2, VPG's blocks, no
# exploration), trained to 560 learner steps (about 1,180 attempts at 4 samples per insert)
# and read on its first 1,000 attempts (`sag eval attempts --first 1000`).
#
#   bash results/grasp/first1000.sh train ROW SEED    # -> runs/grasp-ROW-f1000-sSEED (about 8 min; 13 with a Mask R-CNN)
#   bash results/grasp/first1000.sh collect ROW SEED  # -> results/grasp/first1000/ROW-sSEED/
#   bash results/grasp/first1000.sh clear ROW SEED    # its last checkpoint, greedy, on the committed clear-6 trials
#   bash results/grasp/first1000.sh table             # -> results/grasp/first1000/table.md (+ .json), runs.png,
#                                                     #    clear-6-{completion,grasp_success}.md (+ .json)
#
# ROW: vpg (no segmentation), sim (the simulator's masks as h_t), sim-sep (the same with a gap cut
# where two masks meet, env.mask_h separated), uois (the initial segmenter), sag (the SaG
# fine-tuned segmenter). `table` also reads the seed-0 runs of results/grasp/downstream/{vpg,uois,sag}/,
# trained with the same recipe to 2,646 steps: their first 1,000 attempts are the same protocol.
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
out=results/grasp/first1000
what=${1:?train, collect, clear or table}
variant_of() { case "$1" in sim-sep) echo sim ;; *) echo "$1" ;; esac; }
# --row ROW=FILE,... for every row with FILE under this folder's runs (and EXTRA, a folder, first)
rows_of() {  # PATTERN [EXTRA]
  local row f files
  for row in vpg sim sim-sep uois sag; do
    files=()
    [ -n "${2:-}" ] && [ -f "$2/$row/$1" ] && files+=("$2/$row/$1")
    for f in "$out/$row"-s[0-9]*/"$1"; do [ -f "$f" ] && files+=("$f"); done
    [ ${#files[@]} -gt 0 ] && rows+=(--row "$row=$(IFS=,; echo "${files[*]}")")
  done
  return 0
}
case "$what" in
  train|collect|clear)
    row=${2:?ROW}; seed=${3:?SEED}
    case "$row" in vpg|sim|sim-sep|uois|sag) ;; *) echo "first1000.sh: unknown row $row" >&2; exit 2 ;; esac
    run=runs/grasp-$row-f1000-s$seed
    mask=(); [ "$row" = sim-sep ] && mask=(env MASK_H=separated)
    if [ "$what" = train ]; then
      tag=f1000-s$seed; [ "$row" = sim-sep ] && tag=sep-f1000-s$seed
      seeds=(); [ "$seed" = 0 ] || seeds=(--set "run.seed=$seed" --set "learner.seed=$seed")
      "${mask[@]}" env TAG=$tag bash results/grasp/downstream.sh train "$(variant_of "$row")" 2400 \
        --set learner.max_steps=560 "${seeds[@]}"
      exit 0
    fi
    dest=$out/$row-s$seed
    if [ "$what" = clear ]; then
      [ -f "$dest/last.pt" ] || { echo "first1000.sh clear: $dest/last.pt: collect it first" >&2; exit 2; }
      "${mask[@]}" env CKPT="$dest/last.pt" bash results/grasp/downstream.sh fresh "$(variant_of "$row")" \
        actors/testcases/clear-6.jsonl "$dest"
      exit 0
    fi
    mkdir -p "$dest"
    $SAG eval attempts --run "$run" --last 1000 --first 1000 --out "$dest" > /dev/null
    cp "$run/history.jsonl" "$run/config.yaml" "$dest/"
    ckpt=$(ls "$run"/checkpoints/ckpt-*.pt | tail -1)
    cp "$ckpt" "$dest/last.pt"; (cd "$dest" && sha256sum last.pt | cut -d' ' -f1 > last.pt.sha256)
    echo "$dest"
    ;;
  table)
    rows=(); rows_of attempts.json results/grasp/downstream
    $SAG eval runs "${rows[@]}" --window first --against vpg --out "$out/table.md" --plot "$out/runs.png"
    # the 560-step checkpoints, greedy, on clear-6 (`clear`): this folder's runs only (the seed-0
    # runs of ../downstream/ were evaluated at 2,646 steps)
    rows=(); rows_of clear-sag-grasp-only-clear-6.json
    if [ ${#rows[@]} -gt 0 ]; then
      for rate in completion grasp_success; do
        $SAG eval runs "${rows[@]}" --window $rate --against vpg --out "$out/clear-6-$rate.md"
      done
    fi
    ;;
  *) echo "first1000.sh: train, collect, clear or table, not $what" >&2; exit 2 ;;
esac
