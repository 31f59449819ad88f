# One recipe for every service (BuildKit: Docker 23+, or DOCKER_BUILDKIT=1 on older engines).
# The target picks the base, EXTRAS the service group:
#   docker build -f deploy/Dockerfile --target runtime --build-arg EXTRAS=record .
#   docker build -f deploy/Dockerfile --target gpu --build-arg EXTRAS=predictor,perception .
# `runtime` has no torch (services run exported ONNX models on the CPU); `gpu` swaps in
# onnxruntime-gpu with the CUDA 12 and cuDNN 9 libraries it loads (deploy/compose.gpu.yml).
#
# PYTHON_IMAGE is any Debian-based image with Python 3.11+ and its venv module: python:3.11-slim
# by default, or a local one where no image registry is reachable (deploy/compose_check.sh
# makes lrognav-base:bookworm with debootstrap). A build secret `pip_ca` (a CA bundle file) is
# handed to pip as PIP_CERT, for networks that inspect TLS; without it pip uses its own bundle.
ARG PYTHON_IMAGE=python:3.11-slim

FROM ${PYTHON_IMAGE} AS base
ENV PYTHONUNBUFFERED=1 MUJOCO_GL=egl HF_HUB_OFFLINE=1 PIP_DISABLE_PIP_VERSION_CHECK=1
# EGL with Mesa's software renderer for offscreen MuJoCo rendering (the sim, the camera);
# openssl for `lrognav certs`. Skipped when the base has them already.
RUN pkgs="libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libglib2.0-0 openssl ca-certificates" \
 && if ! dpkg -s $pkgs >/dev/null 2>&1; then \
      apt-get update \
      && apt-get install -y --no-install-recommends $pkgs \
      && rm -rf /var/lib/apt/lists/*; \
    fi
# A venv, so one recipe serves python:3.11-slim and a distribution's Python (PEP 668).
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services

# scikit-fmm (the planner's fast marching) publishes no wheel for every Python, and pip would
# build it from source in every image that needs it: build it once here, with a compiler the
# runtime images never carry (and Python's headers where the base lacks them). Its version
# spec is pyproject.toml's.
FROM base AS wheels
RUN --mount=type=secret,id=pip_ca --mount=type=cache,target=/root/.cache/pip \
    if [ -s /run/secrets/pip_ca ]; then export PIP_CERT=/run/secrets/pip_ca; fi \
 && headers="$(python3 -c 'import os, sysconfig; print(os.path.exists(sysconfig.get_paths()["include"] + "/Python.h"))')" \
 && apt-get update \
 && apt-get install -y --no-install-recommends g++ $([ "$headers" = True ] || echo python3-dev) \
 && spec="$(python3 -c 'import tomllib; d = tomllib.load(open("pyproject.toml", "rb")); print(next(r for r in d["project"]["optional-dependencies"]["planner"] if r.startswith("scikit-fmm")))')" \
 && pip wheel --no-deps --wheel-dir /wheels "$spec"

FROM base AS runtime
ARG EXTRAS=record
RUN --mount=type=secret,id=pip_ca --mount=type=cache,target=/root/.cache/pip \
    --mount=type=bind,from=wheels,source=/wheels,target=/wheels \
    if [ -s /run/secrets/pip_ca ]; then export PIP_CERT=/run/secrets/pip_ca; fi \
 && pip install --find-links /wheels ".[${EXTRAS}]"
CMD ["lrognav", "--help"]

FROM base AS gpu
ARG EXTRAS=predictor,perception
# onnxruntime-gpu's `cuda,cudnn` extras bring the CUDA 12 runtime and cuDNN 9 as wheels, so the
# host needs only the NVIDIA driver and the container toolkit. No torch: the services run the
# exported ONNX models (LROGNAV_*_DEVICE=cuda picks the CUDA provider, with a CPU fallback);
# the loader finds the wheels' libraries through ld.so.conf, as it would a system CUDA.
RUN --mount=type=secret,id=pip_ca --mount=type=cache,target=/root/.cache/pip \
    --mount=type=bind,from=wheels,source=/wheels,target=/wheels \
    if [ -s /run/secrets/pip_ca ]; then export PIP_CERT=/run/secrets/pip_ca; fi \
 && pip install --find-links /wheels ".[${EXTRAS}]" \
 && pip uninstall -y onnxruntime \
 && pip install "onnxruntime-gpu[cuda,cudnn]>=1.20" \
 && python3 -c "import glob, site; print(*glob.glob(site.getsitepackages()[0] + '/nvidia/*/lib'), sep='\n')" \
      > /etc/ld.so.conf.d/nvidia-wheels.conf \
 && ldconfig
CMD ["lrognav", "--help"]
