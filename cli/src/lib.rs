//! The command line's input glue, as a library so that the fuzz targets and tests reach the
//! same code the binary runs: argument parsing (`args`), frame decoding (`frame`) and depth
//! files (`depth`).

pub mod args;
pub mod depth;
pub mod frame;
