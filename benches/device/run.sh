#!/usr/bin/env bash
# Run THERE (a GPU machine, one call of at most 10 minutes), after benches/device/prepare.sh
# here, carrying .device: every figure BENCHMARKS.md needs, written to $OUT:
#   env.txt             card, driver, versions, date, Vulkan adapter
#   engine.json/.md     bench-report: device limits, cost model, host figures, inference times
#                       with the default GEMM tiling and tuned (the choices tabulated)
#   tuning.json         the tuned tilings (a table for --tuning-table / ED_TUNING_TABLE)
#   peer_check.txt      the PyTorch peer against the engine's outputs (must say "matches")
#   peer_tiny.json, peer_paper.json   PyTorch timings (eager fp32/fp16, CUDA graphs, compile)
#   criterion.txt       kernel and network benches (throughput per kernel at paper shapes)
# Each stage has its own time limit (555 s in all) so that one slow stage cannot eat the
# others' time; the peer writes its JSON after every mode, so a cut stage keeps what it has.
# QUICK=1 shrinks everything (a rehearsal on lavapipe: ED_ADAPTER=llvmpipe QUICK=1).
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-/tmp/bench-out}
WORK=/tmp/bench-work
mkdir -p "$OUT" "$WORK"
BIN=.device/bin
export ED_ADAPTER=${ED_ADAPTER:-nvidia} XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp} PYTHONUNBUFFERED=1

# Vulkan loader and the NVIDIA ICD, when the image lacks them.
if ! ldconfig -p | grep -q libvulkan.so.1; then
  for f in .device/gl/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
  ldconfig
fi
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -e /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
  export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
# diffusers (and what it needs) are not in the GPU image.
if ! python3 -c 'import diffusers' 2>/dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .device/whl/*.whl && export PYTHONPATH=/tmp/site
fi

{
  date -u
  nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>/dev/null || echo "no nvidia-smi"
  python3 -c 'import torch, transformers, diffusers; print("torch", torch.__version__, "cuda", torch.version.cuda, "transformers", transformers.__version__, "diffusers", diffusers.__version__)'
  git log -1 --format='engine commit %H %cd' 2>/dev/null || true
} > "$OUT/env.txt" 2>&1
cat "$OUT/env.txt"

if [ "${QUICK:-0}" = 1 ]; then
  K=1; STEPS=2; REPS=1; PRESETS=tiny; BENCH_PRESETS=tiny; PEER_REPS=2; BENCHES=kernels; FILTER=elementwise_bytes
else
  # The default weights are the tiny preset; the paper preset runs on random weights.
  K=1,4,8; STEPS=20; REPS=5; PRESETS=paper; BENCH_PRESETS=tiny,paper; PEER_REPS=10; BENCHES="kernels inference"; FILTER=
fi

# 1. Engine: limits, cost, host figures, inference (default weights + random paper preset).
timeout 215 "$BIN/bench-report" --weights weights/default.safetensors --presets "$PRESETS" --save-weights "$WORK" \
  --candidates "$K" --steps "$STEPS" --reps "$REPS" --json "$OUT/engine.json" --peer-vectors "$WORK/peer_vectors.safetensors" \
  --tuning default,measure --save-tuning "$OUT/tuning.json" \
  2>&1 | tee "$OUT/engine.md"

# 2. Peer: correctness first, then timings at K = 4 (the issue's target configuration).
timeout 40 python3 benches/peer/peer.py check --weights weights/default.safetensors --vectors "$WORK/peer_vectors.safetensors" 2>&1 | tee "$OUT/peer_check.txt"
PEER_K=$([ "${QUICK:-0}" = 1 ] && echo 1 || echo 4)
timeout 50 python3 benches/peer/peer.py time --weights weights/default.safetensors --candidates "$PEER_K" --steps "$STEPS" --reps "$PEER_REPS" --json "$OUT/peer_tiny.json" 2>&1 | tail -8
if [ -e "$WORK/paper-random.safetensors" ]; then
  timeout 100 python3 benches/peer/peer.py time --weights "$WORK/paper-random.safetensors" --candidates "$PEER_K" --steps "$STEPS" --reps "$PEER_REPS" --json "$OUT/peer_paper.json" 2>&1 | tail -8
fi

# 3. Criterion: every kernel at paper shapes (each tuned on the spot), the network's parts
# and the whole inference (with the tilings bench-report tuned).
export ED_BENCH_PRESETS=$BENCH_PRESETS ED_BENCH_CANDIDATES=$K
[ -e "$OUT/tuning.json" ] && export ED_TUNING_TABLE="$OUT/tuning.json"
for b in $BENCHES; do
  tuning=$([ "$b" = kernels ] && echo measure || echo default)
  [ -x "$BIN/$b" ] && ED_TUNING=$tuning timeout 75 "$BIN/$b" --bench --noplot $FILTER 2>&1 | grep -E "^[a-z_0-9]+/|time:|thrpt:" >> "$OUT/criterion.txt"
done
ls -la "$OUT"
