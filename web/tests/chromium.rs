//! Runs the browser suite (`tests/browser.rs`) in headless Chromium on WebGPU as part of
//! `cargo test --workspace`: builds it for wasm32 in its own target folder and hands it to
//! `wasm-bindgen-test-runner`, which drives Chromium through chromedriver with the flags in
//! `webdriver.json`. Missing tools fail the test with what to install (`.ci/run` installs
//! them); nothing is skipped.
#![cfg(not(target_arch = "wasm32"))]

mod common;

use std::path::Path;

use common::tool;
use std::process::Command;

#[test]
fn browser_suite_passes_in_headless_chromium() {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runner = tool(
        "wasm-bindgen-test-runner",
        "ED_WASM_BINDGEN_TEST_RUNNER",
        "cargo install wasm-bindgen-cli --version 0.2.130",
    );
    let chromedriver = tool(
        "chromedriver",
        "CHROMEDRIVER",
        "apt-get install chromium chromium-driver",
    );
    let target_dir = manifest.join("../target/wasm");
    let out = Command::new(env!("CARGO"))
        .current_dir(manifest)
        .args([
            "test",
            "--release",
            "-p",
            "embodied-diffusion-web",
            "--target",
            "wasm32-unknown-unknown",
            "--test",
            "browser",
            "--",
            "--nocapture",
        ])
        .env("CARGO_TARGET_DIR", &target_dir)
        .env("CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER", &runner)
        .env("CHROMEDRIVER", &chromedriver)
        // SwiftShader runs a tiny inference in about half a minute; the default is 20 s.
        .env("WASM_BINDGEN_TEST_TIMEOUT", "600")
        .output()
        .expect("running cargo for the wasm32 browser suite");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The suite's own log lines (rel L2 per output, timings) in this test's output.
    for line in stdout.lines().chain(stderr.lines()) {
        let l = line.trim();
        if l.starts_with("test ")
            || l.contains("rel L2")
            || l.contains("against native")
            || l.contains("WebGPU")
            || l.contains("engine:")
        {
            eprintln!("{l}");
        }
    }
    assert!(
        out.status.success(),
        "the browser suite failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    let passed = stdout
        .lines()
        .any(|l| l.contains("test result: ok. 5 passed"));
    assert!(passed, "expected 5 browser tests to pass:\n{stdout}");
}
