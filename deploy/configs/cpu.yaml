# The `cpu` profile: trains a Stage I singulation policy on 2 cores in under an hour
# (see BENCHMARKS.md for the command and the measured curve).
env:
  object_set: toy-blocks
  num_objects: 6
  layout: packed
net:
  trunk: small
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
