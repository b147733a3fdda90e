//! Errors are values: every failure the engine can meet on bad input or a bad device is
//! one of these, and each message says what was wrong and what to do about it.

use std::fmt;

/// The engine's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong. The fields hold what the `Display` message names (the input, what was
/// expected, what was found); match on the variant to react, print it to tell a person.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)] // the fields: see each variant's message in `Display`
pub enum Error {
    /// No GPU adapter matched the request.
    NoAdapter {
        requested: String,
        available: Vec<String>,
    },
    /// The adapter refused to create a device.
    DeviceRequest(String),
    /// The device was lost (driver reset, removal, destroy); rebuild the engine.
    DeviceLost(String),
    /// The device ran out of memory while allocating or executing.
    OutOfMemory(String),
    /// wgpu reported a validation or internal error: a bug in the engine, please report it.
    Gpu(String),
    /// A tensor or argument has the wrong shape for an operation.
    Shape {
        what: String,
        expected: String,
        got: String,
    },
    /// A weights or vector file could not be parsed.
    Format { file: String, detail: String },
    /// A tensor that a module needs is missing from the weights.
    MissingTensor { name: String },
    /// The weights hold tensors that the module does not use.
    UnexpectedTensors { names: Vec<String> },
    /// A config option has a value the engine does not implement.
    Unsupported { option: String, value: String },
    /// A value (weight, input, pose) is NaN or infinite, or otherwise out of its domain.
    InvalidValue { what: String, detail: String },
    /// Reading or writing a file failed.
    Io { path: String, detail: String },
    /// An inference did not complete within the caller's deadline; it is still in flight.
    Timeout { what: String, waited_ms: f64 },
    /// A call that blocks the thread, which WebGPU in a browser cannot do (its device,
    /// mappings and errors arrive on the page's event loop); `instead` names the async call.
    Blocking { call: String, instead: String },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NoAdapter { requested, available } => {
                write!(f, "no GPU adapter found for {requested}")?;
                if available.is_empty() {
                    write!(f, " (no adapters at all)")?;
                } else {
                    write!(f, " (available: {})", available.join("; "))?;
                }
                write!(
                    f,
                    ". Install a Vulkan driver: on Debian/Ubuntu without a GPU, \
                     `apt-get install mesa-vulkan-drivers` gives the CPU driver lavapipe; \
                     or choose another backend with WGPU_BACKEND=vulkan|metal|dx12|gl, \
                     or use the CPU reference backend"
                )
            }
            Error::DeviceRequest(m) => write!(f, "the GPU adapter refused to create a device: {m}"),
            Error::DeviceLost(m) => {
                write!(f, "the GPU device was lost ({m}); rebuild the engine to continue")
            }
            Error::OutOfMemory(m) => write!(
                f,
                "GPU out of memory ({m}); use a smaller input, fewer candidates, or a GPU with more memory"
            ),
            Error::Gpu(m) => write!(f, "GPU error (an engine bug, please report it): {m}"),
            Error::Shape { what, expected, got } => {
                write!(f, "wrong shape for {what}: expected {expected}, got {got}")
            }
            Error::Format { file, detail } => write!(f, "cannot read {file}: {detail}"),
            Error::MissingTensor { name } => write!(
                f,
                "tensor `{name}` is missing from the weights; check that the file was exported for this model config"
            ),
            Error::UnexpectedTensors { names } => {
                let shown: Vec<&str> = names.iter().take(8).map(|s| s.as_str()).collect();
                write!(
                    f,
                    "the weights hold {} tensor(s) the model does not use: {}{}; the config does not match the file",
                    names.len(),
                    shown.join(", "),
                    if names.len() > 8 { ", ..." } else { "" }
                )
            }
            Error::Unsupported { option, value } => write!(
                f,
                "config option `{option}` = {value} is not supported by this engine"
            ),
            Error::InvalidValue { what, detail } => write!(f, "invalid {what}: {detail}"),
            Error::Blocking { call, instead } => write!(
                f,
                "{call} blocks until the GPU answers, which WebGPU in a browser cannot do: use {instead}"
            ),
            Error::Io { path, detail } => write!(f, "{path}: {detail}"),
            Error::Timeout { what, waited_ms } => write!(
                f,
                "{what} did not complete within {waited_ms:.1} ms and is still in flight: \
                 collect it again later, or, if the device is wedged, drop this engine and \
                 open a new one (it opens a new device)"
            ),
        }
    }
}

impl std::error::Error for Error {}

/// Checks that a shape equals the expected one.
pub(crate) fn expect_shape(what: &str, got: &[usize], expected: &[usize]) -> Result<()> {
    expect_shape_of(|| what.to_string(), got, expected)
}

/// [`expect_shape`] with the name built only when the shapes differ: checks on the
/// per-inference path format nothing (and so allocate nothing) when they pass.
pub(crate) fn expect_shape_of(
    what: impl FnOnce() -> String,
    got: &[usize],
    expected: &[usize],
) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::Shape {
            what: what(),
            expected: format!("{expected:?}"),
            got: format!("{got:?}"),
        })
    }
}

pub(crate) fn to_u32(what: &str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::InvalidValue {
        what: what.to_string(),
        detail: format!("{v} exceeds the kernels' 32-bit indexing"),
    })
}

/// Checks that a tensor of `len` elements is addressable by the kernels' u32 indices.
pub fn check_len(what: &str, len: usize) -> Result<()> {
    to_u32(what, len).map(|_| ())
}
