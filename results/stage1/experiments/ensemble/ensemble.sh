#!/usr/bin/env bash
# Stage I as an ensemble of independent runs of sag.pt's recipe (the field recipe, other seeds):
# the greedy push reads the mean of their PushNet Q-maps (`sag eval singulation --ensemble`).
#   bash results/stage1/experiments/ensemble/ensemble.sh train [K]   # run K of the recipe, seeds K (default 2; about 30 min)
#   bash results/stage1/experiments/ensemble/ensemble.sh dev         # sag.pt + seed1 on the 50 development trials
#   bash results/stage1/experiments/ensemble/ensemble.sh eval        # the rows on the 200 committed trials
#   bash results/stage1/experiments/ensemble/ensemble.sh all [VIEWS [SETS]]  # every run of the recipe (sag.pt,
#                        # seed1, seedK.pt here) on the 200 committed toy and the 100 novel trials (SETS: "toy novel"):
#                        # rows sag-ensN[-VIEWS], --push-views VIEWS (none)
#   bash results/stage1/experiments/ensemble/ensemble.sh fresh [N [ROWS]]  # and on N never-committed trials (ROWS:
#                        # "heuristic sag-stage1 sag-ens3 sag-stage1-flip sag-ensN-flip"; sag-ens3 was run on the first 50)
#   bash results/stage1/experiments/ensemble/ensemble.sh dev-ladder   # the four runs + mirror view on the 50 development
#                        # trials, with and without the ladder at test time -> dev-ens4-flip{,-ladder}/, and sag.pt
#                        # with it (dev-stage1-flip-ladder/; without it: ../views/dev-flip/)
#   LADDER=1 (all, fresh): G, d(G) and m_t of the state at the smallest of 6-10 cm not yet met
#                        # (`--set env.cluster_ladder=true`, test time only; the runs trained at 6 cm) -> rows ...-ladder
#   bash results/stage1/experiments/ensemble/ensemble.sh fisher
# The baselines get the same: `no-ht-ens2` is the two committed runs of SaG without h_t.
set -euo pipefail
cd "$(dirname "$0")/../../../.."
SAG=${SAG:-sag}
here=results/stage1/experiments/ensemble
s0=results/stage1/sag.pt s1=results/stage1/experiments/seed1/seed1.pt s2=$here/seed2.pt
nh0=results/stage1/baselines/no-ht/no-ht.pt nh1=results/stage1/baselines/no-ht-1/no-ht-1.pt
ladder=(); lsuffix=""
[ "${LADDER:-0}" = 1 ] && { ladder=(--set env.cluster_ladder=true); lsuffix=-ladder; }
ev() { local out=$1; shift; $SAG eval singulation --workers 2 --resume --push-mask inside --out "$out" "$@"; }
# every run of the recipe committed: sag.pt, seed1 and the seedK.pt trained here (K = 2, 3, ...)
members=("$s1" $(ls $here/seed[0-9]*.pt | sort -V))
ens=(); for m in "${members[@]}"; do ens+=(--ensemble "$m"); done
n_all=$(( ${#members[@]} + 1 ))
case "${1:?train, dev, dev-ladder, eval, all, fresh or fisher}" in
  train)
    k=${2:-2}
    bash results/stage1/train.sh 4500 stage1-field-s$k --set net.q_upsample=centred --set net.push_lookahead=25 \
      --set learner.max_steps=1723 --set run.seed=$k --set learner.seed=$k
    last=$(ls runs/stage1-field-s$k/checkpoints/ckpt-*.pt | tail -1)
    cp "$last" $here/seed$k.pt; (cd $here && sha256sum seed$k.pt | cut -d' ' -f1 > seed$k.pt.sha256)
    cp runs/stage1-field-s$k/config.yaml $here/seed$k-config.yaml
    cp runs/stage1-field-s$k/history.jsonl $here/seed$k-history.jsonl
    ;;
  dev-ladder)
    dev=(--trials-file actors/testcases/singulation-dev-6.jsonl --push-views flip)
    ev $here/dev-ens$n_all-flip --policy sag --checkpoint $s0 "${ens[@]}" "${dev[@]}"
    ev $here/dev-ens$n_all-flip-ladder --policy sag --checkpoint $s0 "${ens[@]}" "${dev[@]}" --set env.cluster_ladder=true
    ev $here/dev-stage1-flip-ladder --policy sag --checkpoint $s0 "${dev[@]}" --set env.cluster_ladder=true  # sag.pt alone
    $SAG eval compare "ladder=$here/dev-ens$n_all-flip-ladder/singulation-sag.json" \
      "flip=$here/dev-ens$n_all-flip/singulation-sag.json" --out $here/fisher-dev-ladder.md > /dev/null
    ;;
  dev)
    ev $here/dev-ens2 --policy sag --checkpoint $s0 --ensemble $s1 --trials-file actors/testcases/singulation-dev-6.jsonl
    ;;
  eval)
    ev results/singulation/toy/sag-ens3 --policy sag --checkpoint $s0 --ensemble $s1 --ensemble $s2
    ev results/singulation/toy/sag-ens2 --policy sag --checkpoint $s0 --ensemble $s1
    ev results/singulation/toy/stage1-no-ht-ens2 --policy sag --checkpoint $nh0 --ensemble $nh1
    ev results/singulation/novel/sag-ens3 --policy sag --checkpoint $s0 --ensemble $s1 --ensemble $s2 \
      --trials-file actors/testcases/singulation-novel-6.jsonl
    ;;
  all)
    v=${2:-none} sets=${3:-toy novel}; suffix=${v/#none/}; suffix=${suffix:+-$suffix}
    for set in $sets; do
      case $set in
        toy) t=() ;;
        novel) t=(--trials-file actors/testcases/singulation-novel-6.jsonl) ;;
        *) echo "ensemble.sh all: toy or novel, not $set" >&2; exit 2 ;;
      esac
      ev results/singulation/$set/sag-ens$n_all$suffix$lsuffix --policy sag --checkpoint $s0 "${ens[@]}" --push-views "$v" \
        "${ladder[@]}" "${t[@]}"
    done
    ;;
  fresh)
    n=${2:-100} seed=300000
    out=results/singulation/fresh-toy
    tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
    $SAG testcases --only singulation-6 --seed $seed --count "$n" --out "$tmp" > /dev/null
    mkdir -p $out; cp "$tmp/singulation-6.jsonl" "$out/trials-seed$seed.jsonl"
    t=(--trials-file "$out/trials-seed$seed.jsonl")
    for row in ${3:-heuristic sag-stage1 sag-ens3 sag-stage1-flip sag-ens$n_all-flip}; do
      case $row in
        heuristic) $SAG eval singulation --workers 2 --resume --policy heuristic "${t[@]}" --out $out/heuristic ;;
        sag-stage1) ev $out/$row --policy sag --checkpoint $s0 "${t[@]}" ;;
        sag-ens3) ev $out/$row --policy sag --checkpoint $s0 --ensemble $s1 --ensemble $s2 "${t[@]}" ;;
        sag-stage1-flip) ev $out/$row --policy sag --checkpoint $s0 --push-views flip "${t[@]}" ;;
        sag-ens$n_all-flip) ev $out/$row --policy sag --checkpoint $s0 "${ens[@]}" --push-views flip "${t[@]}" ;;
        sag-ens$n_all-flip-ladder) ev $out/$row --policy sag --checkpoint $s0 "${ens[@]}" --push-views flip \
          --set env.cluster_ladder=true "${t[@]}" ;;
        *) echo "ensemble.sh fresh: no row $row" >&2; exit 2 ;;
      esac
    done
    ;;
  fisher)
    cmp() { $SAG eval compare "$1" "$2" --out "$3" > /dev/null; echo "$3"; }
    toy=results/singulation/toy
    cmp ens3=$toy/sag-ens3/singulation-sag.json sag=$toy/sag-stage1/singulation-sag.json $here/fisher-ens3-sag.md
    cmp ens3=$toy/sag-ens3/singulation-sag.json heuristic=$toy/heuristic/singulation-heuristic.json $here/fisher-ens3-heuristic.md
    cmp ens2=$toy/sag-ens2/singulation-sag.json sag=$toy/sag-stage1/singulation-sag.json $here/fisher-ens2-sag.md
    cmp ens2=$toy/sag-ens2/singulation-sag.json no-ht-ens2=$toy/stage1-no-ht-ens2/singulation-sag.json $here/fisher-ens2-no-ht-ens2.md
    e=$toy/sag-ens$n_all/singulation-sag.json  # every run of the recipe, without the view
    if [ -f $e ]; then
      cmp ens$n_all=$e sag=$toy/sag-stage1/singulation-sag.json $here/fisher-ens$n_all-sag.md
      cmp ens$n_all=$e ens3=$toy/sag-ens3/singulation-sag.json $here/fisher-ens$n_all-ens3.md
      cmp ens$n_all=$e heuristic=$toy/heuristic/singulation-heuristic.json $here/fisher-ens$n_all-heuristic.md
    fi
    fr=results/singulation/fresh-toy
    if [ -d $fr/sag-ens3 ]; then
      cmp ens3=$fr/sag-ens3/singulation-sag.json sag=$fr/sag-stage1/singulation-sag.json $here/fisher-fresh-ens3-sag.md
      cmp ens3=$fr/sag-ens3/singulation-sag.json heuristic=$fr/heuristic/singulation-heuristic.json $here/fisher-fresh-ens3-heuristic.md
    fi
    ;;
  *) echo "ensemble.sh: train, dev, eval, all, fresh or fisher, not $1" >&2; exit 2 ;;
esac
