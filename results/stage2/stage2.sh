#!/usr/bin/env bash
# Stage II as the paper trains it (issue #22 point 3), then Stage III, the whole SaG policy, on
# VPG's clutter trials (point 4):
#   bash results/stage2/stage2.sh train SECONDS [--set ...]   # resumable: the same command again
#   bash results/stage2/stage2.sh publish                     # last checkpoint -> results/stage2/sag-stage2.pt
#   bash results/stage2/stage2.sh eval [TRIALS_FILE...]       # Stage III on clear-6 / clear-10 -> results/stage3/sag/
#                                                             # (OUT=DIR: another folder, e.g. for fresh trials)
# TRUNK=train (each of the three): the variant that trains its own copy of the extractor and trunk
# with GraspNet (`learner.stage2_trunk: train`, run stage2-rg2-trunk, sag-stage2-trunk.pt). Its
# PushNet drifts with the trunk, so Stage III takes the pushes from results/stage1/sag.pt and the
# grasps from this checkpoint (`sag eval clear --grasp-checkpoint`: VPG's separate push and grasp
# networks) -> results/stage3/sag-trunk/.
# MASKS=initial (eval only): h_t, m_t and the rule's d(G) from the initial Mask R-CNN
# (results/segmentation/initial/segmenter.pt, trained on toy-block scenes, never on VPG's blocks)
# instead of the simulator's segmentation, the input the VPG rows never had -> results/stage3/sag-maskrcnn/
# (sag-trunk-maskrcnn/ with TRUNK=train).
# MASKS=vpg (eval only): the same from results/segmentation/initial-vpg/segmenter.pt, the initial
# segmenter trained further on toy-block and VPG-block scenes (results/segmentation/initial-vpg/)
# -> a folder with -maskrcnn-vpg.
# ENS=3 (eval only, with TRUNK=train): the pushes from the mean of the push Q-maps of Stage I's
# three runs (results/stage1/experiments/ensemble/) -> a folder with -ens3 before -edge10.
# EDGE=0.10 (eval only): `push_mask: inside` with the stroke's end 10 cm inside the edge
# (`env.push_edge_margin`), VPG's longest block, instead of the toy blocks' 5 cm that Stage I
# trained with -> a folder with -edge10 after the others' suffixes.
#
# Stage II starts from results/stage1/sag.pt (step 1,723) with PushNet, the feature extractor and
# the trunk frozen (`learner.stage2_trunk: freeze`: PushNet's Q-maps stay exactly Stage I's) and
# trains GraspNet's head in scattered scenes (`env.layout: scattered`) of 6 of VPG's blocks with
# the RG2, VPG's grasp-only protocol as results/grasp/downstream.sh (no exploration, every grasp the
# argmax, m_t all ones), to learner step 4,369: 2,646 Stage II steps, the grasp-only rows' budget, so
# SaG's two stages together take the 4,369 steps that `downstream.sh train vpg-push-grasp` gets.
# The state's h_t is the simulator's segmentation, as in Stage I.
#
# Stage III (`sag eval clear --mode sag`): push (PushNet's greedy push within the `inside` mask of
# Stage I) while d(G) > 0 at 6 cm, grasp (GraspNet's argmax) once singulated, on the committed
# clutter trials of the grasp-only rows, 6 and 10 blocks, RG2, VPG's blocks.
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
what=${1:?train, publish or eval}
trunk=${TRUNK:-freeze}
case "$trunk" in
  freeze) run_id=stage2-rg2 ckpt=sag-stage2.pt evalout=results/stage3/sag
    policy=(--checkpoint results/stage2/sag-stage2.pt) ;;
  train) run_id=stage2-rg2-trunk ckpt=sag-stage2-trunk.pt evalout=results/stage3/sag-trunk
    policy=(--checkpoint results/stage1/sag.pt --grasp-checkpoint results/stage2/sag-stage2-trunk.pt) ;;
  *) echo "stage2.sh: TRUNK is freeze or train, not $trunk" >&2; exit 2 ;;
esac
scene=(--set env.layout=random --set env.object_set=vpg-blocks --set env.gripper=rg2)
evalsets=()  # the variant's env settings at test time
case "${MASKS:-sim}" in
  sim) ;;
  initial) evalout=$evalout-maskrcnn
    evalsets=(--set env.segmenter=maskrcnn --set env.segmenter_checkpoint=results/segmentation/initial/segmenter.pt) ;;
  vpg) evalout=$evalout-maskrcnn-vpg
    evalsets=(--set env.segmenter=maskrcnn --set env.segmenter_checkpoint=results/segmentation/initial-vpg/segmenter.pt) ;;
  *) echo "stage2.sh: MASKS is sim, initial or vpg, not $MASKS" >&2; exit 2 ;;
esac
case "${ENS:-1}" in  # ENS=3 (eval only, TRUNK=train): the pushes from the 3-run Stage I ensemble -> -ens3
  1) ;;
  3) [ "$trunk" = train ] || { echo "stage2.sh: ENS=3 needs TRUNK=train (the pushes from Stage I's runs)" >&2; exit 2; }
    evalout=$evalout-ens3
    policy+=(--ensemble results/stage1/experiments/seed1/seed1.pt --ensemble results/stage1/experiments/ensemble/seed2.pt) ;;
  *) echo "stage2.sh: ENS is 1 or 3, not $ENS" >&2; exit 2 ;;
esac
case "${EDGE:-0.05}" in
  0.05) ;;
  0.10) evalout=$evalout-edge10; evalsets+=(--set env.push_edge_margin=0.10) ;;
  *) echo "stage2.sh: EDGE is 0.05 or 0.10, not $EDGE" >&2; exit 2 ;;
esac
case "$what" in
  train)
    seconds=${2:?SECONDS}; shift 2
    $SAG up --config deploy/configs/cpu.yaml --run-id "$run_id" --actors 2 --labelers 0 --duration "$seconds" \
      --set learner.stage=2 --set learner.stage2_trunk=$trunk --set learner.init_from=results/stage1/sag.pt \
      --set learner.max_steps=4369 --set env.num_objects=6 --set actor.frame_pairs=false \
      --set actor.epsilon_start=0 --set actor.epsilon_min=0 --set actor.explore_heuristic=0 \
      "${scene[@]}" --set env.layout=scattered "$@"
    ;;
  publish)
    last=$(ls "runs/$run_id"/checkpoints/ckpt-*.pt | tail -1)
    dest=results/stage2; [ "$trunk" = train ] && dest=results/stage2/trunk
    mkdir -p "$dest"
    cp "$last" "results/stage2/$ckpt"
    (cd results/stage2 && sha256sum "$ckpt" | cut -d' ' -f1 > "$ckpt.sha256")
    cp "runs/$run_id/config.yaml" "runs/$run_id/history.jsonl" "$dest/"
    $SAG eval attempts --run "runs/$run_id" --last 1000 --out "$dest"
    $SAG history plot "runs/$run_id" --out "$dest/history.png" > /dev/null
    echo "results/stage2/$ckpt <- $last"
    ;;
  eval)
    shift
    [ $# -gt 0 ] || set -- actors/testcases/clear-6.jsonl actors/testcases/clear-10.jsonl
    evalout=${OUT:-$evalout}
    mkdir -p "$evalout"
    for trials in "$@"; do
      $SAG eval clear --policy sag "${policy[@]}" --mode sag --push-mask inside \
        --workers 2 --trials-file "$trials" "${scene[@]}" "${evalsets[@]}" --out "$evalout"
    done
    ;;
  *) echo "stage2.sh: train, publish or eval, not $what" >&2; exit 2 ;;
esac
