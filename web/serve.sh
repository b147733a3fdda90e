#!/usr/bin/env bash
# Builds the bindings, puts the shipped weights and example frames beside the demo page,
# and serves it: web/serve.sh [port], then open http://localhost:PORT/ in a WebGPU browser
# (Chromium on Linux: --enable-unsafe-webgpu). Needs the wasm32 target and wasm-bindgen-cli
# at the version in Cargo.lock (docs/browser.md).
set -euo pipefail
cd "$(dirname "$0")/.."
port="${1:-8080}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/wasm}"
cargo build --release -p embodied-diffusion-web --target wasm32-unknown-unknown --lib
wasm-bindgen --target web --out-dir web/www/pkg \
  "$CARGO_TARGET_DIR/wasm32-unknown-unknown/release/embodied_diffusion_web.wasm"
mkdir -p web/www/assets
cp weights/default.safetensors examples/corridor.png examples/gate_ugv.png web/www/assets/
echo "serving http://localhost:$port/"
exec python3 -m http.server "$port" --directory web/www
