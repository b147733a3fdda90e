#!/usr/bin/env bash
# The project's test command: installs what the tests need and is missing, then runs
# formatting, clippy and the tests.
#
#   ./test.sh           everything (what CI runs): fmt, clippy, the whole workspace's tests,
#                       the Python package built into target/py-venv and its pytest suite
#   ./test.sh --quick   day-to-day: the engine's, scenes, fuzz and evaluation-library tests,
#                       the conformance kernel, op, vector and tiny-network tests and the
#                       repository checks; no browser, ROS 2, simulator, trainer, CLI,
#                       paper-scale, soak, robustness or Python-package suites
#
# Installing needs root (or sudo) for Debian packages; without it the script says which
# command to run and stops. Each phase prints its time.
set -euo pipefail
cd "$(dirname "$0")"

quick=false
for arg in "$@"; do
  case "$arg" in
    --quick) quick=true ;;
    -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) echo "test.sh: unknown argument \`$arg\` (use --quick, or none)" >&2; exit 2 ;;
  esac
done

phase_start=$SECONDS
phase() {
  echo "== test.sh: $1 ($((SECONDS - phase_start)) s since the last phase)"
  phase_start=$SECONDS
}

# Debian packages, as root or through sudo; otherwise the command to run.
apt_install() {
  local why="$1"; shift
  echo "test.sh: installing $* ($why)"
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      sudo="sudo"
    else
      echo "test.sh: cannot install without root: run" >&2
      echo "    sudo apt-get install -y --no-install-recommends $*" >&2
      echo "then ./test.sh again" >&2
      exit 1
    fi
  fi
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update
  $sudo apt-get install -y --no-install-recommends "$@"
}

# GPU tests run on lavapipe (Mesa's CPU Vulkan driver) when no Vulkan driver is present.
if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1 && ! ls /etc/vulkan/icd.d/*.json >/dev/null 2>&1; then
  apt_install "the GPU tests run on lavapipe, Mesa's CPU Vulkan driver" mesa-vulkan-drivers libvulkan1
fi

if ! $quick; then
  # The ROS 2 node's interop test talks to an independent DDS peer: Python cyclonedds in a
  # venv under target/ (the test finds it there, or at ED_DDS_PYTHON).
  if ! target/dds-peer/bin/python -c "import cyclonedds.domain" >/dev/null 2>&1; then
    if ! python3 -m venv --help >/dev/null 2>&1; then
      apt_install "the DDS peer's Python venv" python3-venv
    fi
    echo "test.sh: installing cyclonedds 11.0.1 into target/dds-peer (the ROS 2 interop test's independent DDS peer)"
    python3 -m venv target/dds-peer
    target/dds-peer/bin/pip install --quiet cyclonedds==11.0.1
  fi
  # The PyTorch trainer's tests (train/tests/torch_trainer.rs: torchrun on gloo, the
  # equivalence with the candle trainer) and the bag converter's (cli/tests/from_bag.rs,
  # whose bag Python rosbags writes): a venv under target/ (the tests find it there, or at
  # ED_TORCH_PYTHON).
  if ! target/torch-venv/bin/python -c "import torch, transformers, diffusers, safetensors, rosbags" >/dev/null 2>&1; then
    if ! python3 -m venv --help >/dev/null 2>&1; then
      apt_install "the PyTorch trainer's Python venv" python3-venv
    fi
    echo "test.sh: installing torch, transformers, diffusers and rosbags into target/torch-venv (the PyTorch trainer's and the bag converter's tests; about 3 GB from PyPI, a few minutes, once)"
    python3 -m venv target/torch-venv
    target/torch-venv/bin/pip install --quiet torch==2.16.0 transformers==5.27.1 diffusers==0.43.0 \
      safetensors==0.8.0 numpy==2.4.6 rosbags==0.11.9
  fi
  # The browser suite (web/tests/chromium.rs): headless Chromium with WebGPU (SwiftShader),
  # chromedriver, the wasm32 target and wasm-bindgen-test-runner pinned to the wasm-bindgen
  # in Cargo.lock (they must match exactly).
  if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
    apt_install "the browser tests run in headless Chromium" chromium chromium-driver
  fi
  if command -v rustup >/dev/null 2>&1 && ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
    echo "test.sh: adding the wasm32-unknown-unknown target (the browser build)"
    rustup target add wasm32-unknown-unknown
  fi
  WASM_BINDGEN_VERSION=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/[^0-9.]/, ""); print; exit }' Cargo.lock)
  if [ "$(wasm-bindgen-test-runner --version 2>/dev/null | awk '{print $2}')" != "$WASM_BINDGEN_VERSION" ]; then
    echo "test.sh: building wasm-bindgen-cli $WASM_BINDGEN_VERSION (the browser tests' runner must match Cargo.lock; about 10 minutes on 2 cores, once)"
    cargo install wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION" --force
  fi
fi
if command -v rustup >/dev/null 2>&1; then
  rustup component add rustfmt clippy >/dev/null 2>&1 || true
fi
# wgpu's Vulkan loader warns without it; harmless but noisy.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
phase "set up"

cargo fmt --all --check
phase "rustfmt"

if $quick; then
  packages=(-p embodied-diffusion -p embodied-diffusion-conformance -p embodied-diffusion-scenes
    -p embodied-diffusion-eval -p embodied-diffusion-fuzz)
  cargo clippy "${packages[@]}" --all-targets -- -D warnings
  phase "clippy"
  # The conformance crate's kernel, op, vector and tiny-network tests; the paper-scale
  # network, the end-to-end engine, submission, robustness and soak suites run in full mode.
  conformance=(-p embodied-diffusion-conformance --lib --test kernels --test native --test denoise
    --test attention_naive --test diffusers_vectors --test reference_vectors --test allocations
    --test weights_format --test network)
  others=(-p embodied-diffusion -p embodied-diffusion-scenes -p embodied-diffusion-fuzz)
  cargo test "${others[@]}" --no-run
  cargo test "${conformance[@]}" --no-run
  cargo test -p embodied-diffusion-eval --lib --no-run
  cargo test -p embodied-diffusion-cli --test repository --no-run
  phase "building the tests"
  cargo test "${others[@]}"
  cargo test "${conformance[@]}" -- --skip paper_network
  # The evaluation library's unit tests, not its closed-loop suites.
  cargo test -p embodied-diffusion-eval --lib
  # Links in the docs and import circles (cli/tests/repository.rs).
  cargo test -p embodied-diffusion-cli --test repository
  phase "quick tests"
  exit 0
fi

cargo clippy --workspace --all-targets -- -D warnings
# The engine as an app builds it: the facade only (no `internals`, which the workspace's
# tools turn on), default backends.
cargo clippy -p embodied-diffusion --all-targets -- -D warnings
phase "clippy"

df -h . | tail -n 1
cargo test --workspace --exclude embodied-diffusion-python --no-run
phase "building the tests"
# The Python package's tests are below, against the built extension (not a cargo test).
cargo test --workspace --exclude embodied-diffusion-python
phase "tests"

# The Python package (python/): installed from source into a venv under target/ as a user
# installs it (`pip install ./python`: maturin builds the extension in release), then its
# pytest suite, which also compares results with the CLI built above.
if ! target/py-venv/bin/python -c "import numpy, pytest, PIL" >/dev/null 2>&1; then
  if ! python3 -m venv --help >/dev/null 2>&1; then
    apt_install "the Python package's test venv" python3-venv
  fi
  echo "test.sh: creating target/py-venv with numpy, pytest and Pillow (the Python package's tests)"
  python3 -m venv target/py-venv
  target/py-venv/bin/pip install --quiet numpy pytest pillow
fi
target/py-venv/bin/pip install --quiet --force-reinstall --no-deps ./python
ED_CLI="$PWD/target/debug/embodied-diffusion" target/py-venv/bin/python -m pytest -q python/tests
phase "python package"
