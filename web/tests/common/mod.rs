//! What the native drivers of the browser tests share.

use std::path::PathBuf;

/// A tool's path: `$env` if set, else the first `program` on PATH or in ~/.cargo/bin;
/// missing, a panic that says how to install it (`.ci/run` does).
pub fn tool(program: &str, env: &str, hint: &str) -> PathBuf {
    if let Some(p) = std::env::var_os(env) {
        return PathBuf::from(p);
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    let home_cargo = std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo/bin"));
    std::env::split_paths(&path)
        .chain(home_cargo)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
        .unwrap_or_else(|| panic!("{program} not found (set {env} or install it: {hint})"))
}
