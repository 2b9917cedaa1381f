# The `paper` profile (a GPU): DenseNet-121 trunk, 224 x 224 heightmaps, 16 orientations,
# VPG's optimiser and discount. Stage I; run Stage II with
#   sag learner --config deploy/configs/paper.yaml --stage 2 --from runs/<id>/checkpoints/<file>
env:
  object_set: toy-blocks
  num_objects: 10
  layout: packed
  # the network reads k and the heightmap size (224 at 2 mm) from here
  num_rotations: 16
  heightmap_resolution: 0.002
net:
  trunk: densenet121
learner:
  stage: 1
  device: cuda
  batch_size: 16
  gamma: 0.5
  lr: 0.0001
  momentum: 0.9
  weight_decay: 0.00002
  weights_every_steps: 50
actor:
  device: cpu
replay:
  # fault in both tables' byte budget (2 x 1 GiB) before the first transition: a filling
  # table's ingest then runs as a full one's (replay/heap.py; `sag bench replay`)
  reserve_bytes: 2147483648
