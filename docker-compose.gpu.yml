# GPU override: the learner (and the labeler's Mask R-CNN) on an NVIDIA GPU.
#
#   docker compose -f docker-compose.yml -f docker-compose.gpu.yml up -d --scale actor=8
#
# Needs the NVIDIA Container Toolkit on the host. The image is the same: torch==2.14.1 from PyPI
# is a CUDA build. Set GPU_COUNT / LEARNER_GPU_IDS in .env to pick devices.
services:
  learner:
    environment:
      SAG_LEARNER_DEVICE: cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${LEARNER_GPU_COUNT:-1}
              capabilities: [gpu]

  labeler:
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${LABELER_GPU_COUNT:-1}
              capabilities: [gpu]
