# The `cpu` profile: trains a Stage I singulation policy on 2 cores (results/stage1/README.md
# has the command, the curve and the evaluation).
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
  # the schedule counts learner steps (carried with the weights), so it resumes with the
  # learner's checkpoint across runs; epsilon 0.5 -> 0.2 by learner step ~1,500 (~3,000 actions)
  epsilon_clock: learner
  epsilon_decay: 0.9994
  epsilon_min: 0.2
  # 60 % of the exploratory pushes are the scripted heuristic's (off-policy data that reaches
  # rewarded states); the paper and VPG explore uniformly at random (0.0)
  explore_heuristic: 0.6
  # Stage I reads the simulator's segmentation: no frame pairs for a labeler
  frame_pairs: false
  # the greedy push (and the bootstrap max) among the pushes that can move something, read off
  # the heightmap (a greedy push from elsewhere changes nothing: 22 of 24 at learner step 500 of
  # the first run without it), and whose stroke ends 5 cm inside the workspace's edge (with
  # `movable` alone 102 of 200 trials lost a block over the edge); uniform exploration draws
  # from the same set. Evaluate with `sag eval singulation --push-mask inside`.
  push_mask: inside
net:
  trunk: small
  input_downsample: 2
  stem_width: 2
  small_width: 16
  head_width: 32
learner:
  stage: 1
  batch_size: 8
  # Adam: SGD at VPG's 1e-4 moves a network trained from scratch too slowly for a few
  # thousand steps; gradients clipped against the first bootstraps' outliers
  optimizer: adam
  lr: 2.0e-4
  grad_clip_norm: 10.0
  # the actors wait for replay's pauses most of the time: give the learner both cores
  torch_threads: 2
  weights_every_steps: 25
  # every 250 steps, all kept: the learning curve evaluates them (lab/curve.py)
  checkpoint_every_steps: 250
  keep_checkpoints: 1000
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
