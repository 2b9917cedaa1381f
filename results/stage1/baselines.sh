#!/usr/bin/env bash
# The paper's Stage I baselines (Fig. "bs") with the recipe of train.sh and the same learner-step
# budget as results/stage1/sag.pt (the transitions follow: replay's samples_per_insert fixes the
# ratio), each evaluated on the 200 committed trials with its own Q filter and the recipe's push mask:
#   bash results/stage1/baselines.sh STEPS [NAME...]     (names: vpg no-mt no-ht maskall maskone;
#                                                         NAME-K: another run of NAME, with run.seed K;
#                                                         ladder: SaG itself with env.cluster_ladder,
#                                                         an experiment: -> results/stage1/experiments/ladder/;
#                                                         margin: SaG itself with DQfD's large-margin loss
#                                                         on the heuristic's pushes, weight 1.0 (DQfD's);
#                                                         gamma: SaG itself with discount 0.8, not VPG's 0.5;
#                                                         pretrain: DQfD's pretraining phase, the first
#                                                         PRETRAIN_STEPS (500) of the STEPS on the heuristic's
#                                                         pushes alone with the large-margin loss, then
#                                                         sag.pt's recipe from that checkpoint)
#   bash results/stage1/baselines.sh table               (-> results/stage1/baselines/{table.md,fisher.md,baselines.png})
#   bash results/stage1/baselines.sh eval NAME...        (evaluate the committed checkpoints again; WORKERS=2)
#   bash results/stage1/baselines.sh fisher NAME...      (an experiment's fisher.md: sag.pt, seed1 and the
#                                                         heuristic against it on the 200 trials)
#   VIEWS=flip bash results/stage1/baselines.sh eval NAME... / table   (each policy with `--push-views flip`, as
#                                                         SaG's row sag-stage1-flip: rows stage1-NAME-flip,
#                                                         the table in results/stage1/baselines/flip/)
# STEPS: sag.pt's learner step (`summary.txt`: 1723). Each baseline trains from scratch with
# sag.pt's recipe (cpu.yaml and train.sh's network: net.q_upsample centred, net.push_lookahead 25),
# with its own inputs, reward and filter. About 1.1 learner steps/s on 2 cores (25-30 min each).
# The paper: SaG-maskall and SaG-maskone have no m_t input and filter the Q-maps by h_t / m_t.
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
R=results/singulation/toy
VIEWS=${VIEWS:-none}
views=(--push-views "$VIEWS") suffix=${VIEWS/#none/}; suffix=${suffix:+-$suffix}
if [ "${1:-}" = table ]; then
  # every baseline evaluated so far beside SaG and the heuristic, on the same 200 trials; one-sided
  # Fisher tests of SaG against each baseline at each p (with VIEWS: the rows of those views alone)
  args=("SaG=$R/sag-stage1$suffix/singulation-sag.json" "heuristic=$R/heuristic/singulation-heuristic.json")
  for d in "$R"/stage1-*"$suffix"/; do
    name=$(basename "$d"); name=${name#stage1-}
    if [ -z "$suffix" ]; then [[ $name =~ -(flip|shift|flip-shift)$ ]] && continue; else name=${name%"$suffix"}; fi
    [[ $name =~ -ens[0-9]+$ ]] && continue  # ensembles: results/stage1/experiments/ensemble/
    # the label carries the filter: singulation-sag.json, singulation-sag-maskall.json, ...
    for j in "$d"singulation-*.json; do [ -f "$j" ] && args+=("$name=$j"); done
  done
  out=results/stage1/baselines${suffix:+/${suffix#-}}
  mkdir -p "$out"
  $SAG eval plot --results "${args[@]}" --out "$out/baselines.png" --table "$out/table.md" > /dev/null
  {
    echo "# SaG against its baselines on the 200 committed trials"
    echo
    echo "Made by \`${suffix:+VIEWS=$VIEWS }bash results/stage1/baselines.sh table\` (one-sided Fisher exact tests, same trials)."
    for a in "${args[@]:2}"; do
      echo; echo "## SaG against ${a%%=*}"; echo
      $SAG eval compare "${args[0]}" "$a"
    done
  } > "$out/fisher.md"
  echo "$out/table.md $out/fisher.md $out/baselines.png"
  exit 0
fi
# each baseline's settings (sets: its `sag up` overrides; filter: its Q filter, in training and test)
baseline() {
  local base=$1 seed=()
  evalsets=()  # env settings the policy's state needs at test time too
  pre=()       # a first phase's `sag up` overrides (run stage1-NAME-demos), empty: none
  if [[ $1 =~ ^(.*)-([0-9]+)$ ]]; then  # another run: other seeds for the scenes, actors and network
    base=${BASH_REMATCH[1]}; seed=(--set run.seed="${BASH_REMATCH[2]}" --set learner.seed="${BASH_REMATCH[2]}")
  fi
  case $base in
    vpg) sets=(--set env.push_reward=vpg --set net.use_mask_h=false --set net.use_mask_m=false); filter=none ;;
    no-mt) sets=(--set net.use_mask_m=false); filter=none ;;
    no-ht) sets=(--set net.use_mask_h=false); filter=none ;;
    maskall) sets=(--set actor.q_filter=mask_all --set net.use_mask_m=false); filter=mask_all ;;
    maskone) sets=(--set actor.q_filter=mask_one --set net.use_mask_m=false); filter=mask_one ;;
    ladder) evalsets=(--set env.cluster_ladder=true); sets=("${evalsets[@]}"); filter=none ;;
    margin) sets=(--set learner.demo_margin_weight=1.0); filter=none ;;
    gamma) sets=(--set learner.gamma=0.8); filter=none ;;
    pretrain) sets=(); filter=none  # every action the heuristic's (epsilon 1, all scripted): DQfD's demonstrations
      pre=(--set learner.demo_margin_weight=1.0 --set actor.epsilon_start=1 --set actor.epsilon_min=1
           --set actor.explore_heuristic=1 --set learner.max_steps="${PRETRAIN_STEPS:-500}") ;;
    *) echo "unknown baseline $1" >&2; exit 2 ;;
  esac
  sets+=("${seed[@]}")
  [ ${#pre[@]} -eq 0 ] || pre+=("${seed[@]}")
}
# where run $1 keeps its checkpoint folder (home) and its evaluation (evals): the experiments of SaG
# itself (ladder, margin, gamma, pretrain) stay out of the baselines' table
where() {
  home=results/stage1/baselines/$1 evals=$R/stage1-$1$suffix
  [[ $1 =~ ^(ladder|margin|gamma|pretrain)(-[0-9]+)?$ ]] && { home=results/stage1/experiments/$1 evals=results/stage1/experiments/$1/eval$suffix; }
  return 0
}
# the committed checkpoint of baseline $1 on the 200 trials (WORKERS processes; --resume keeps what is logged)
evaluate() {
  baseline "$1"; where "$1"
  $SAG eval singulation --policy sag --checkpoint "$home/$1.pt" --q-filter "$filter" \
      --push-mask inside "${views[@]}" "${evalsets[@]}" --workers "${WORKERS:-2}" --resume --out "$evals"
}
if [ "${1:-}" = fisher ]; then
  shift
  for name in "$@"; do
    where "$name"
    mine=$(ls "$evals"/singulation-sag*.json | head -1)
    {
      echo "# SaG's experiment $name against the field recipe's two runs and the heuristic (200 committed trials)"
      echo
      echo "Made by \`bash results/stage1/baselines.sh fisher $name\` (\`sag eval compare\`, one-sided Fisher exact tests, same trials)."
      for a in "sag.pt=$R/sag-stage1/singulation-sag.json" "seed1=$R/sag-stage1-seed1/singulation-sag.json" \
               "heuristic=$R/heuristic/singulation-heuristic.json"; do
        echo; echo "## ${a%%=*} against $name"; echo
        $SAG eval compare "$a" "$name=$mine" | grep '^|'
      done
    } > "$home/fisher.md"
    echo "$home/fisher.md"
  done
  exit 0
fi
if [ "${1:-}" = eval ]; then
  shift
  for name in "$@"; do evaluate "$name"; done
  exit 0
fi
steps=$1; shift
names=${*:-vpg no-mt no-ht maskall maskone}
for name in $names; do
  baseline "$name"; where "$name"
  run=runs/stage1-$name out=$home
  mkdir -p runs
  if [ ${#pre[@]} -gt 0 ]; then  # the first phase, then the recipe resumes from its last checkpoint
    $SAG up --config deploy/configs/cpu.yaml --run-id "stage1-$name-demos" --actors 2 --labelers 0 \
        --set net.q_upsample=centred --set net.push_lookahead=25 "${pre[@]}" 2>&1 | tee "$run-demos.up.log"
    sets+=(--set "learner.init_from=$(ls "$run-demos"/checkpoints/ckpt-*.pt | tail -1)")
  fi
  $SAG up --config deploy/configs/cpu.yaml --run-id "stage1-$name" --actors 2 --labelers 0 \
      --set net.q_upsample=centred --set net.push_lookahead=25 "${sets[@]}" --set learner.max_steps="$steps" \
      2>&1 | tee "$run.up.log"
  # the folder of this run only: its last checkpoint, config, history, plot and sag up's summary
  rm -rf "$out" && mkdir -p "$out"
  cp "$(ls "$run"/checkpoints/ckpt-*.pt | tail -1)" "$out/$name.pt"
  (cd "$out" && sha256sum "$name.pt" | cut -d' ' -f1 > "$name.pt.sha256")
  cp "$run/config.yaml" "$run/history.jsonl" "$out/"
  if [ ${#pre[@]} -gt 0 ]; then
    cp "$run-demos/config.yaml" "$out/demos-config.yaml" && cp "$run-demos/history.jsonl" "$out/demos-history.jsonl"
  fi
  $SAG history plot "$run" --out "$out/history.png" > /dev/null
  sed -n '/=== sag up: summary/,$p' "$run.up.log" | sed 1d | grep -E '^(role|router|replay|learner|actor-[0-9]+|labeler-[0-9]+) ' > "$out/summary.txt"
  evaluate "$name"
done
