//! `embodied-diffusion conformance` on every vector file in `conformance/reference/`.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn conformance_cli_passes_every_reference_vector() {
    passes_every_reference_vector(&[]);
}

#[test]
fn conformance_cli_passes_every_reference_vector_on_the_native_cpu_backend() {
    passes_every_reference_vector(&["--backend", "cpu"]);
}

fn passes_every_reference_vector(backend: &[&str]) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../conformance/reference");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (the repository's conformance/reference/ folder)",
                dir.display()
            )
        })
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 4,
        "expected the reference vectors in {}",
        dir.display()
    );
    let out = Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
        .arg("conformance")
        .args(backend)
        .args(&files)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "conformance failed:\n{stdout}");
    let last = stdout.lines().last().unwrap_or_default();
    assert!(
        last.ends_with(" 0 failed") && !last.starts_with("0 passed"),
        "closing line: {last}"
    );
}

#[test]
fn conformance_cli_fails_on_a_bad_file() {
    let bad = std::env::temp_dir().join("embodied-diffusion-bad-vector.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_embodied-diffusion"))
        .arg("conformance")
        .arg(&bad)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success());
    assert!(
        stdout.contains("FAIL")
            && stdout.contains("not a valid safetensors file")
            && stdout.trim_end().ends_with("0 passed, 1 failed"),
        "{stdout}"
    );
}
