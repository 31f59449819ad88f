# One recipe for every service. The target picks the base, EXTRAS the service group:
#   docker build -f deploy/Dockerfile --target runtime --build-arg EXTRAS=record .
#   docker build -f deploy/Dockerfile --target gpu --build-arg EXTRAS=predictor,perception-torch .
# `runtime` has no torch (services run exported ONNX models); `gpu` adds the CUDA builds.
ARG PYTHON_IMAGE=python:3.11-slim

FROM ${PYTHON_IMAGE} AS base
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 MUJOCO_GL=egl HF_HUB_OFFLINE=1
# EGL for offscreen MuJoCo rendering (the sim); harmless elsewhere.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services

FROM base AS runtime
ARG EXTRAS=record
RUN pip install ".[${EXTRAS}]"
CMD ["lrognav", "--help"]

FROM base AS gpu
ARG EXTRAS=predictor,perception-torch
# torch 2.14.1 is a CUDA 13 build that brings its CUDA libraries as wheels; the host needs only
# the NVIDIA driver and the container toolkit. onnxruntime-gpu takes over ONNX inference.
RUN pip install ".[${EXTRAS}]" \
 && pip uninstall -y onnxruntime \
 && pip install "onnxruntime-gpu>=1.18"
CMD ["lrognav", "--help"]
