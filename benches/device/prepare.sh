#!/usr/bin/env bash
# Run HERE (the development machine) before a GPU call: builds what benches/device/run.sh
# runs there into .device/ (ignored by git; carry it), because the GPU machine has PyTorch
# and CUDA but no Rust toolchain, no network and maybe no Vulkan loader.
#   .device/bin/   bench-report and the criterion bench executables (stripped)
#   .device/gl/    the Vulkan loader (Debian's libvulkan1), unpacked there if missing
#   .device/whl/   wheels the GPU image lacks (diffusers and what it needs beyond the image)
set -euo pipefail
cd "$(dirname "$0")/../.."
grep -qx '/.device/' .git/info/exclude 2>/dev/null || echo '/.device/' >> .git/info/exclude
rm -rf .device && mkdir -p .device/bin .device/gl .device/whl

cargo build --release -p embodied-diffusion-benches --bin bench-report
cp target/release/bench-report .device/bin/
# Criterion benches: `cargo bench --no-run` prints each executable's path.
cargo bench -p embodied-diffusion-benches --no-run --message-format=json 2>/dev/null \
  | python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "bench" in m["target"]["kind"]:
        print(m["target"]["name"], m["executable"])' \
  | while read -r name exe; do [ "$name" = scenes ] || cp "$exe" ".device/bin/$name"; done
strip .device/bin/* || true

( cd .device/gl && apt-get download libvulkan1 >/dev/null 2>&1 ) || echo "warning: could not download libvulkan1 (the GPU machine must have a loader)"
# diffusers needs importlib_metadata beyond the image (its other needs are there, with
# huggingface-hub >= 1.32 and safetensors >= 0.8). Pure-Python wheels, one pip call each.
for w in diffusers==0.43.0 importlib_metadata; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp --platform any -d .device/whl "$w"
done
du -sh .device .device/*
echo "carry .device in the run call; command: bash benches/device/run.sh"
