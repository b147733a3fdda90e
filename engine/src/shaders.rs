//! The WGSL sources, one file per op family under `shaders/`, each compiled with
//! `common.wgsl` (shared helpers) prepended.

/// Shared helper functions (erf, activations, PCG hash).
pub const COMMON: &str = include_str!("../../shaders/common.wgsl");

/// Every shader family the engine compiles, by name.
pub const FAMILIES: &[(&str, &str)] = &[
    ("matmul", include_str!("../../shaders/matmul.wgsl")),
    ("norm", include_str!("../../shaders/norm.wgsl")),
    ("attention", include_str!("../../shaders/attention.wgsl")),
    ("conv2d", include_str!("../../shaders/conv2d.wgsl")),
    ("resample", include_str!("../../shaders/resample.wgsl")),
    (
        "elementwise",
        include_str!("../../shaders/elementwise.wgsl"),
    ),
    ("embed", include_str!("../../shaders/embed.wgsl")),
    ("reduce", include_str!("../../shaders/reduce.wgsl")),
    ("sampler", include_str!("../../shaders/sampler.wgsl")),
    ("planning", include_str!("../../shaders/planning.wgsl")),
    ("peak", include_str!("../../shaders/peak.wgsl")),
];

/// The full source of a family (common helpers + family file), or `None` if unknown.
pub fn source(family: &str) -> Option<String> {
    FAMILIES
        .iter()
        .find(|(n, _)| *n == family)
        .map(|(_, s)| format!("{COMMON}\n{s}"))
}

/// Parses and validates one family with naga, as the GPU driver would before compiling it.
#[cfg(test)]
pub(crate) fn validate(family: &str) -> Result<naga::Module, String> {
    let src = source(family).ok_or_else(|| format!("unknown shader family {family}"))?;
    let module = naga::front::wgsl::parse_str(&src).map_err(|e| e.emit_to_string(&src))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .map_err(|e| e.emit_to_string(&src))?;
    Ok(module)
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_shader_family_validates_with_naga() {
        for (family, _) in super::FAMILIES {
            if let Err(e) = super::validate(family) {
                panic!("shader family `{family}` does not validate:\n{e}");
            }
        }
    }

    #[test]
    fn every_shader_file_is_listed() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders");
        for entry in std::fs::read_dir(dir).unwrap() {
            let name = entry.unwrap().file_name().into_string().unwrap();
            let stem = name.trim_end_matches(".wgsl");
            assert!(
                stem == "common" || super::FAMILIES.iter().any(|(n, _)| *n == stem),
                "shaders/{name} is not compiled by the engine: add it to FAMILIES"
            );
        }
    }
}
