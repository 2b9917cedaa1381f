# The `cpu` profile: trains a Stage I singulation policy on 2 cores in under an hour
# (see BENCHMARKS.md for the command and the measured curve).
env:
  object_set: toy-blocks
  num_objects: 6
  layout: packed
  # connected components merge a packed pile into one mask (d(G) = 0), so Stage I reads
  # the simulator's segmentation. Without noise: merge/split noise drawn afresh for every
  # frame changes d(G) of an unchanged scene (P(some event) ~ 0.6 per step with 6 objects),
  # so the push reward, computed from the segmentation, became mostly noise and the first
  # 45-minute run learned nothing (results/README.md).
  segmenter: ground-truth
  merge_prob: 0.0
  split_prob: 0.0
actor:
  # reach epsilon_min (0.1) after ~1,600 actions instead of VPG's ~8,000: runs here are short
  epsilon_decay: 0.999
  # half of the exploratory pushes are the scripted heuristic's (off-policy data that reaches
  # rewarded states); the paper and VPG explore uniformly at random (0.0)
  explore_heuristic: 0.5
net:
  trunk: small
  input_downsample: 2
  stem_width: 2
  small_width: 16
  head_width: 32
learner:
  stage: 1
  batch_size: 8
  # the actors wait for replay's pauses most of the time: give the learner both cores
  torch_threads: 2
  weights_every_steps: 25
  checkpoint_every_steps: 200
  target_sync_steps: 100
  # bootstrap from the max Q(s') the actors attach (they compute it when they act on s'): a
  # step then costs the prediction alone, >= 5x the samples/s of the target network's 16
  # orientations of s' (`sag bench learner --parts target`); staler by the actors' weight lag
  target: actor
replay:
  checkpoint_period_s: 120
  tables:
    # each transition is sampled about 4 times (VPG trains ~2 samples per action): on 2 cores an
    # actor step costs ~2 core-seconds and a learner sample ~0.5, so this balances data and updates
    - {name: push, min_size_to_sample: 32, samples_per_insert: 4.0, error_buffer: 100.0}
    - {name: grasp, min_size_to_sample: 32, samples_per_insert: 4.0, error_buffer: 100.0}
