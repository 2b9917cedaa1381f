# `make run`: a short local run on a CPU. Stage I (singulation), 6 toy blocks in a packed
# start, the small trunk, small batches, frequent weight broadcasts so every data path
# moves within two minutes.
run:
  seed: 0
env:
  object_set: toy-blocks
  num_objects: 6
  layout: packed
  # connected components merge a packed pile into one mask (d(G) = 0), so Stage I reads
  # the simulator's segmentation with merge/split noise: an imperfect, UOIS-like segmenter
  segmenter: ground-truth
  merge_prob: 0.1
  split_prob: 0.05
net:
  trunk: small
  input_downsample: 2
  stem_width: 2
  small_width: 16
  head_width: 32
learner:
  stage: 1
  batch_size: 4
  weights_every_steps: 10
  checkpoint_every_steps: 50
  target_sync_steps: 50
replay:
  checkpoint_period_s: 30
  tables:
    - {name: push, min_size_to_sample: 8, max_bytes: 268435456}
    - {name: grasp, min_size_to_sample: 8, max_bytes: 268435456}
actor:
  weights_wait_s: 20
