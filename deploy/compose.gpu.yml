# The laptop's services on an NVIDIA GPU (driver + NVIDIA container toolkit on the host):
#   LROGNAV_ROBOT_ADDR=192.168.1.10 \
#     docker compose -f docker-compose.yml -f deploy/compose.gpu.yml --profile laptop up
# The `gpu` image has onnxruntime-gpu with its CUDA 12 and cuDNN 9 wheels (deploy/Dockerfile),
# and each service's onnxruntime device is cuda (a CPU fallback when the provider cannot start:
# the services' logs say which ran). Without this file the laptop runs the same models on the CPU.
x-gpu: &gpu
  image: lrognav/gpu:0.1.0
  build:
    context: .
    dockerfile: deploy/Dockerfile
    target: gpu
    args:
      EXTRAS: "predictor,perception"
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: all
            capabilities: [gpu]

services:
  laptop-goal-predictor:
    <<: *gpu
    environment:
      LROGNAV_GOAL_PREDICTOR_DEVICE: cuda
      NVIDIA_VISIBLE_DEVICES: all
  laptop-perception:
    <<: *gpu
    environment:
      LROGNAV_PERCEPTION_DEVICE: cuda
      NVIDIA_VISIBLE_DEVICES: all
  laptop-room-clip:
    <<: *gpu
    environment:
      LROGNAV_ROOM_CLIP_DEVICE: cuda
      NVIDIA_VISIBLE_DEVICES: all
