#!/usr/bin/env bash
# Train the `base` goal predictor (Swin-B widths, 384 x 384 input) on one GPU within a single
# 10-minute device run, export it to ONNX with its model card, and leave everything under $OUT.
#
#   bash benchmarks/gpu_train_base.sh            # on the device machine (one H100), from the repo root
#   bash benchmarks/gpu_train_base.sh --smoke    # here, on a CPU: tiny config, 16 samples, 2 steps
#
# Steps (each resumable: rerunning skips what is there):
#  1. environment: the machine's python with CUDA torch (the device image has torch, onnx,
#     onnxruntime, opencv, scipy); what lrognav needs beyond it (pydantic, scikit-fmm, ...)
#     from wheels carried in .whl/ (see deploy notes in the function below), lrognav itself from
#     this checkout on PYTHONPATH (no install, no network);
#  2. data: `lrognav dataset build` on procedural houses $HOUSES (never a Gibson floor, so never a
#     development floor), $SAMPLES samples, dataset seed $DATA_SEED, 100-sample shards, one
#     process per core; a validation set on other houses ($VAL_HOUSES, seed $VAL_SEED);
#  3. cache at the model's input size (384; smoke: 96);
#  4. `lrognav train --config base --device cuda --amp`, $STEPS steps at most, stopped (and
#     checkpointed) by --max-minutes when the run's 10 minutes are close: the minutes left after
#     the data steps, less $EXPORT_RESERVE_MIN for the export;
#  5. `lrognav export` (parity against torch on real samples) and the card beside it.
# $OUT gets: log.txt, run.json, train_log.csv, loss_curves.png, the model card (.md),
# summary.json (sizes, sha256, step reached, wall times) and the ONNX file when it fits the
# 16 MiB a file that comes back (base does not: about 350 MB; its sha256 is in summary.json).
set -euo pipefail

SMOKE=0
if [[ "${1:-}" == "--smoke" ]]; then SMOKE=1; shift; fi
if [[ $# -gt 0 ]]; then echo "usage: $0 [--smoke]" >&2; exit 2; fi

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
T0=$(date +%s)
OUT=${OUT:-$ROOT/runs/gpu_base$([[ $SMOKE == 1 ]] && echo _smoke)}
WORK=${WORK:-/tmp/lrognav_gpu_base$([[ $SMOKE == 1 ]] && echo _smoke)}
mkdir -p "$OUT" "$WORK"
exec > >(tee -a "$OUT/log.txt") 2>&1

PY=${PYTHON:-python3}
BUDGET_MIN=${BUDGET_MIN:-9.5}          # the device run's 10 minutes, less a margin
EXPORT_RESERVE_MIN=${EXPORT_RESERVE_MIN:-1.5}
if [[ $SMOKE == 1 ]]; then
  CONFIG=tiny; INPUT=96; DEVICE=cpu; AMP=(); STEPS=${STEPS:-2}; BATCH=${BATCH:-4}
  HOUSES=${HOUSES:-procedural:0}; SAMPLES=${SAMPLES:-16}; VAL_HOUSES=${VAL_HOUSES:-procedural:1}
  VAL_SAMPLES=${VAL_SAMPLES:-8}; WORKERS=${WORKERS:-1}; SHARD=8; PARITY=2; TOL=1e-4
else
  # Swin-B at 384^2, batch 16, bf16 autocast: the step budget is set by --max-minutes.
  CONFIG=base; INPUT=384; DEVICE=cuda; AMP=(--amp); STEPS=${STEPS:-1500}; BATCH=${BATCH:-16}
  # The CPU smoke built 12 samples/s on one core after 0.6 s of house preparation: 12,000
  # samples of 200 houses on 16 cores are about 1.5 min, leaving 5-6 min to train.
  HOUSES=${HOUSES:-procedural:5000-5199}; SAMPLES=${SAMPLES:-12000}
  VAL_HOUSES=${VAL_HOUSES:-procedural:5900-5909}; VAL_SAMPLES=${VAL_SAMPLES:-200}
  WORKERS=${WORKERS:-$(nproc)}; SHARD=100; PARITY=4
  # 88 M parameters in fp32 over 384^2: onnxruntime and torch differ by more than the tiny
  # model's 1e-4 through summation order alone; the export still checks the outputs agree.
  TOL=${TOL:-1e-3}
fi
DATA_SEED=${DATA_SEED:-41}
VAL_SEED=${VAL_SEED:-43}

say() { printf '[gpu_train_base %5ss] %s\n' "$(( $(date +%s) - T0 ))" "$*"; }
minutes_left() { "$PY" -c "import sys,time; print(max(0.5, $BUDGET_MIN - (time.time() - $T0) / 60 - $EXPORT_RESERVE_MIN))"; }

# ---- 1. environment -----------------------------------------------------------------------
# Wheels for what the device image lacks, made here (with network) once:
#   echo /.whl/ >> .git/info/exclude
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
#     --implementation cp --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
#     -d .whl pydantic pydantic-core annotated-types typing-inspection scikit-fmm
# and carried with the run (carry: [".whl"]).
if [[ -d .whl ]] && compgen -G ".whl/*.whl" > /dev/null; then
  say "installing the carried wheels into $WORK/site"
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$WORK/site" .whl/*.whl
  export PYTHONPATH="$WORK/site:${PYTHONPATH:-}"
fi
export PYTHONPATH="$ROOT/shared:$ROOT:${PYTHONPATH:-}"
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1
"$PY" - "$DEVICE" <<'EOF'
import importlib, sys
missing = [m for m in ("torch", "onnx", "onnxruntime", "cv2", "scipy", "skfmm", "pydantic",
                       "msgpack", "tqdm", "matplotlib") if importlib.util.find_spec(m) is None]
if missing:
    sys.exit(f"missing Python packages: {', '.join(missing)} (carry them as wheels in .whl/)")
import torch
import lrognav
print(f"lrognav from {lrognav.__file__}; torch {torch.__version__}, "
      f"cuda {torch.cuda.is_available()}"
      + (f" ({torch.cuda.get_device_name(0)})" if torch.cuda.is_available() else ""))
if sys.argv[1] == "cuda" and not torch.cuda.is_available():
    sys.exit("no CUDA device: run with --smoke on a CPU")
EOF
LROGNAV=("$PY" -m lrognav.cli)

# ---- 2. data (procedural houses only; resumable shards) --------------------------------------
T_DATA=$(date +%s)
say "dataset: $SAMPLES samples of $HOUSES (seed $DATA_SEED), $WORKERS workers"
"${LROGNAV[@]}" dataset build --houses $HOUSES --samples "$SAMPLES" --seed "$DATA_SEED" \
  --workers "$WORKERS" --samples-per-shard "$SHARD" --out "$WORK/ds_train" --no-progress
"${LROGNAV[@]}" dataset build --houses $VAL_HOUSES --samples "$VAL_SAMPLES" --seed "$VAL_SEED" \
  --workers "$WORKERS" --samples-per-shard "$SHARD" --out "$WORK/ds_val" --no-progress

# ---- 3. caches at the model's input size ---------------------------------------------------
for part in train val; do
  if [[ ! -f "$WORK/cache_$part/meta.json" ]]; then
    "${LROGNAV[@]}" dataset cache "$WORK/ds_$part" --out "$WORK/cache_$part" \
      --input-size "$INPUT" --workers "$WORKERS" --no-progress
  fi
done
DATA_S=$(( $(date +%s) - T_DATA ))

# ---- 4. train within what is left of the run -------------------------------------------------
MINUTES=$(minutes_left)
say "training --config $CONFIG on $DEVICE for at most $STEPS steps / $MINUTES min"
T_TRAIN=$(date +%s)
"${LROGNAV[@]}" train --config "$CONFIG" --data "$WORK/cache_train" --val-data "$WORK/cache_val" \
  --out "$WORK/run" --steps "$STEPS" --batch-size "$BATCH" --device "$DEVICE" "${AMP[@]}" \
  --max-minutes "$MINUTES" --val-every 250 --val-samples 64 --ckpt-every 250 --log-every 10 \
  --num-workers $(( WORKERS > 4 ? 4 : 0 )) --no-progress \
  $([[ $DEVICE == cpu ]] && echo --threads 1)
TRAIN_S=$(( $(date +%s) - T_TRAIN ))

# ---- 5. export with its card -------------------------------------------------------------------
MODEL="$WORK/lrognav-$CONFIG.onnx"
say "export to $MODEL (parity on $PARITY samples, tolerance $TOL)"
"${LROGNAV[@]}" export "$WORK/run/last.pt" --out "$MODEL" --val-data "$WORK/cache_val" \
  --parity-samples "$PARITY" --tolerance "$TOL"

for f in run.json train_log.csv loss_curves.png; do
  [[ -f "$WORK/run/$f" ]] && cp "$WORK/run/$f" "$OUT/"
done
cp "${MODEL%.onnx}.md" "$OUT/" 2>/dev/null || true
"$PY" - "$MODEL" "$OUT" "$WORK/run/run.json" "$DATA_S" "$TRAIN_S" "$T0" <<'EOF'
import hashlib, json, shutil, sys, time
from pathlib import Path
model, out, run_json = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
size = model.stat().st_size
digest = hashlib.sha256(model.read_bytes()).hexdigest()
run = json.loads(run_json.read_text())
log = (run_json.parent / "train_log.csv").read_text().splitlines()
last = dict(zip(log[0].split(","), log[-1].split(","))) if len(log) > 1 else {}
summary = {"model": model.name, "bytes": size, "sha256": digest,
           "config": run.get("config_name"), "steps_planned": run.get("steps"),
           "step_reached": last.get("step"), "last_log_row": last,
           "data_s": int(sys.argv[4]), "train_s": int(sys.argv[5]),
           "total_s": int(time.time() - float(sys.argv[6])),
           "amp": run.get("amp"), "device": run.get("device")}
if size <= 16 * 2**20:
    shutil.copy(model, out / model.name)
    summary["copied"] = True
(out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
print(json.dumps(summary))
EOF
say "done: $(ls "$OUT" | tr '\n' ' ')"
