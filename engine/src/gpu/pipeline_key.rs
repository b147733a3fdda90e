//! What identifies a compiled pipeline in the context's cache, shared by the context, the
//! graph and the tiling tuner.

/// Key of a compiled pipeline: shader family, entry point, override constants.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub(crate) struct PipelineKey {
    pub family: &'static str,
    pub entry: &'static str,
    /// Sorted (name, value bits) pairs.
    pub constants: Vec<(&'static str, u64)>,
}
