#!/usr/bin/env bash
# Every figure of results/singulation/: `sag eval singulation` under the paper's test (all
# objects on the table), on the committed trials, with deploy/configs/cpu.yaml's env.
#   bash results/singulation/reproduce.sh [WORKERS]     (about 3 hours on 2 cores)
# Interrupted? Run it again: --resume keeps the trials already logged by the same policy, checkpoint
# contents, env and push budget (their run_key); other trials, and logs without a key, run again.
set -euo pipefail
cd "$(dirname "$0")/../.."
W=${1:-2}
SAG=${SAG:-sag}
TOY=actors/testcases/singulation-6.jsonl
NOVEL=actors/testcases/singulation-novel-6.jsonl
ev() { local out=$1; shift; $SAG eval singulation --workers "$W" --resume --out "results/singulation/$out" "$@"; }
# toy blocks: the 200 trials (the oracle on the first 100)
ev toy/random --policy random
ev toy/random-inside --policy random --push-mask inside
ev toy/heuristic --policy heuristic
ev toy/sag-stage1 --policy sag --checkpoint results/stage1/sag.pt --push-mask inside
# a second run of sag.pt's recipe (other seeds; its last checkpoint, as the baselines')
ev toy/sag-stage1-seed1 --policy sag --checkpoint results/stage1/experiments/seed1/seed1.pt --push-mask inside
ev toy/oracle --policy oracle --trials 100
# the paper's baselines, trained by results/stage1/baselines.sh at sag.pt's budget, each with its filter
SAG="$SAG" WORKERS="$W" bash results/stage1/baselines.sh eval vpg no-mt no-ht maskall maskone no-ht-1
# the ensembles of runs of one recipe (sag-ens3, sag-ens2, stage1-no-ht-ens2; 2 workers)
SAG="$SAG" bash results/stage1/experiments/ensemble/ensemble.sh eval
# the state's mirror image averaged in (--push-views flip): sag.pt, the four runs, the baselines
SAG="$SAG" bash results/stage1/experiments/views/views.sh eval
SAG="$SAG" bash results/stage1/experiments/ensemble/ensemble.sh all flip toy
SAG="$SAG" WORKERS="$W" VIEWS=flip bash results/stage1/baselines.sh eval no-ht no-mt maskone maskall vpg
# the four runs without the view (sag-ens4), and the run trained on the mirror image (sag-mirror-flip)
SAG="$SAG" bash results/stage1/experiments/ensemble/ensemble.sh all none toy
SAG="$SAG" WORKERS="$W" bash results/stage1/experiments/mirror/mirror.sh eval
# novel objects of the test split: the 100 trials (the oracle on the first 50)
ev novel/random --policy random --trials-file $NOVEL
ev novel/random-inside --policy random --push-mask inside --trials-file $NOVEL
ev novel/heuristic --policy heuristic --trials-file $NOVEL
ev novel/sag-stage1 --policy sag --checkpoint results/stage1/sag.pt --push-mask inside --trials-file $NOVEL
ev novel/oracle --policy oracle --trials 50 --trials-file $NOVEL
bash "$(dirname "$0")/summarize.sh"
