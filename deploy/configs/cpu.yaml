# The `cpu` profile: trains a Stage I singulation policy on 2 cores in under an hour
# (see BENCHMARKS.md for the command and the measured curve).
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
  batch_size: 8
  weights_every_steps: 25
  checkpoint_every_steps: 200
  target_sync_steps: 100
replay:
  checkpoint_period_s: 120
  tables:
    - {name: push, min_size_to_sample: 32, samples_per_insert: 8.0, error_buffer: 200.0}
    - {name: grasp, min_size_to_sample: 32, samples_per_insert: 8.0, error_buffer: 200.0}
