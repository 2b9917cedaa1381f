#!/usr/bin/env bash
# The paper's downstream grasping experiment (Table "ablation2", issue #22 point 2): grasp-only
# policies trained from scratch in clutter (VPG's random drop of 6 of VPG's blocks, the RG2), one
# per input, everything else equal (deploy/configs/cpu.yaml, learner Stage II with the trunk
# trained, no m_t, and VPG's grasp-only protocol: no exploration, every grasp the argmax of the
# Q-map, as VPG's main.py sets explore_actions = False when grasp_only; the Stage III variant
# explores with probability epsilon: a random primitive at a uniform location, where VPG takes
# that primitive's argmax):
#   vpg   no segmentation (env.segmenter none, no h_t channel): VPG
#   uois  the initial segmenter's masks as h_t (results/segmentation/initial/segmenter.pt): the UOIS-VPG analogue
#   sag   the SaG fine-tuned segmenter's masks as h_t (SAG_SEGMENTER, default
#         results/segmentation/finetune-r5/sag.pt): SaG-VPG
#   sim   the simulator's own masks as h_t (env.segmenter ground-truth): what a perfect segmenter gives
#   MASK_H=separated (any variant with h_t): h_t with a gap cut where two masks meet
#         (env.mask_h), instead of their union, which d_t mostly shows already
# and, for the Stage III comparison (issue #22 point 4), VPG itself:
#   vpg-push-grasp  pushes and grasps, the primitive of the higher max Q at every step
#         (env.primitive_choice policy), VPG's rewards (push 0.5 when the scene changed), no
#         segmentation; Stage III of the learner (both heads); evaluated with --mode vpg
#
#   bash results/grasp/downstream.sh train VARIANT SECONDS [--set ...]   # resumable: same VARIANT again
#   bash results/grasp/downstream.sh eval VARIANT                        # -> results/grasp/downstream/VARIANT/
#   bash results/grasp/downstream.sh fisher VARIANT REF...             # -> downstream/VARIANT/fisher.md
#   bash results/grasp/downstream.sh fresh VARIANT TRIALS.jsonl OUT    # the committed checkpoint on other trials
#     (CKPT=PATH: another checkpoint of the row, e.g. first1000.sh's)
#   TAG=T (all): run runs/grasp-VARIANT-T and folder downstream/VARIANT-T, e.g. a row trained on
#   from a committed checkpoint (`--set learner.init_from=...`) to another budget
#
# eval: success over the last 1,000 training attempts and over the first 1,000 from scratch (the
# paper's "1000 epochs", `sag eval attempts`) and the greedy policy on
# the committed clutter trials, 6 and 10 blocks (`sag eval clear --mode grasp-only`).
set -euo pipefail
cd "$(dirname "$0")/../.."
SAG=${SAG:-sag}
what=${1:?train or eval}; variant=${2:?vpg, uois, sag, sim or vpg-push-grasp}
case "$variant" in
  vpg) inputs=(--set env.segmenter=none --set net.use_mask_h=false) ;;
  uois) inputs=(--set env.segmenter=maskrcnn --set env.segmenter_checkpoint=results/segmentation/initial/segmenter.pt) ;;
  sag) inputs=(--set env.segmenter=maskrcnn --set "env.segmenter_checkpoint=${SAG_SEGMENTER:-results/segmentation/finetune-r5/sag.pt}") ;;
  sim) inputs=(--set env.segmenter=ground-truth) ;;
  vpg-push-grasp) inputs=(--set env.segmenter=none --set net.use_mask_h=false --set env.primitive_choice=policy --set env.push_reward=vpg) ;;
  *) echo "downstream.sh: unknown variant $variant (vpg, uois, sag, sim or vpg-push-grasp)" >&2; exit 2 ;;
esac
if [ -n "${MASK_H:-}" ]; then
  case "$variant" in vpg|vpg-push-grasp) echo "downstream.sh: MASK_H: $variant has no h_t" >&2; exit 2 ;; esac
  inputs+=(--set "env.mask_h=$MASK_H")
fi
scene=(--set env.layout=random --set env.object_set=vpg-blocks --set env.gripper=rg2)
run_id=grasp-$variant${TAG:+-$TAG}
stage=2; mode=grasp-only
[ "$variant" = vpg-push-grasp ] && { stage=3; mode=vpg; }
if [ "$what" = train ]; then
  seconds=${3:?SECONDS}; shift 3
  explore=(--set actor.epsilon_start=0 --set actor.epsilon_min=0)
  [ "$variant" = vpg-push-grasp ] && explore=()
  $SAG up --config deploy/configs/cpu.yaml --run-id "$run_id" --actors 2 --labelers 0 --duration "$seconds" \
    --set learner.stage=$stage --set learner.stage2_trunk=train --set env.num_objects=6 \
    --set net.use_mask_m=false --set actor.explore_heuristic=0 --set actor.push_mask=none \
    "${scene[@]}" "${inputs[@]}" "${explore[@]}" "$@"
  exit 0
fi
out=results/grasp/downstream/$variant${TAG:+-$TAG}
if [ "$what" = fisher ]; then  # one-sided Fisher tests of this row against each REF row, every metric
  shift 2
  [ $# -gt 0 ] || { echo "downstream.sh fisher: name the rows to compare with (e.g. vpg uois)" >&2; exit 2; }
  name=$variant${TAG:+-$TAG}
  {
    echo "# The $name row against $* (VPG's grasp-only protocol)"; echo
    echo 'Made by `bash results/grasp/downstream.sh fisher '"$name $*"'` (`sag eval compare`, one-sided Fisher exact tests).'
    for ref in "$@"; do
      r=results/grasp/downstream/$ref
      echo; echo "## Against $ref: success over the last and the first 1,000 training attempts"; echo
      $SAG eval compare "$ref=$r/attempts.json" "$name=$out/attempts.json"
      for n in 6 10; do
        echo; echo "## Against $ref: the greedy policies on the committed clear-$n trials"; echo
        $SAG eval compare "$ref=$r/clear-sag-grasp-only-clear-$n.json" "$name=$out/clear-sag-grasp-only-clear-$n.json"
      done
    done
  } > "$out/fisher.md"
  echo "$out/fisher.md"
  exit 0
fi
evalset=("${scene[@]}")
for a in "${inputs[@]}"; do [ "$a" = --set ] || case "$a" in env.*) evalset+=(--set "$a") ;; esac; done
if [ "$what" = fresh ]; then  # the row's committed checkpoint, greedy, on a trials file it never saw
  trials=${3:?TRIALS.jsonl}; dest=${4:?OUT folder}
  ckpt=${CKPT:-$out/$variant${TAG:+-$TAG}.pt}
  [ -f "$ckpt" ] || { echo "downstream.sh fresh: $ckpt: no committed checkpoint for this row" >&2; exit 2; }
  $SAG eval clear --policy sag --checkpoint "$ckpt" --mode $mode --workers 2 \
    --trials-file "$trials" "${evalset[@]}" --out "$dest"
  exit 0
fi
[ "$what" = eval ] || { echo "downstream.sh: train, eval, fisher or fresh, not $what" >&2; exit 2; }
mkdir -p "$out"
$SAG eval attempts --run "runs/$run_id" --last 1000 --first 1000 --out "$out"
ckpt=$(ls "runs/$run_id"/checkpoints/ckpt-*.pt | tail -1)
for n in 6 10; do
  $SAG eval clear --policy sag --checkpoint "$ckpt" --mode $mode --workers 2 \
    --trials-file "actors/testcases/clear-$n.jsonl" "${evalset[@]}" --out "$out"
done
