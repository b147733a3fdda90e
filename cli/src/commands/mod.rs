//! One module per subcommand: its arguments and what it runs.

pub(crate) mod conformance;
pub(crate) mod dataset;
pub(crate) mod eval;
pub(crate) mod from_bag;
pub(crate) mod infer;
pub(crate) mod render_scene;
pub(crate) mod soak;
pub(crate) mod train;
pub(crate) mod tune;
