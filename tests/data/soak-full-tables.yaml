# The integration cluster (tests/data/cluster.yaml) with replay tables small enough to be full
# within a minute, so that a soak measures replay's memory with its stored data constant:
# `sag soak --config tests/data/soak-full-tables.yaml ...` (BENCHMARKS.md, sixth soak).
env:
  num_objects: 4
  layout: packed
  segmenter: ground-truth
  merge_prob: 0.1
net:
  trunk: small
  input_downsample: 2
  stem_width: 2
  small_width: 16
  head_width: 32
learner:
  batch_size: 2
  weights_every_steps: 2
  checkpoint_every_steps: 20
  target_sync_steps: 10
replay:
  checkpoint_period_s: 10
  tables:
    - {name: push, min_size_to_sample: 2, max_items: 64}
    - {name: grasp, min_size_to_sample: 2, max_items: 64}
actor:
  weights_wait_s: 30
