//! The engine's errors as Python exceptions (`embodied_diffusion.Error` and the subclasses a
//! caller branches on, defined in `embodied_diffusion/_errors.py`), with the engine's message.

use embodied_diffusion::Error;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyType;

/// The `embodied_diffusion._errors` class a caller catches for `e`.
fn class_name(e: &Error) -> &'static str {
    match e {
        Error::Shape { .. } | Error::InvalidValue { .. } | Error::Unsupported { .. } => {
            "InputError"
        }
        Error::Format { .. }
        | Error::MissingTensor { .. }
        | Error::UnexpectedTensors { .. }
        | Error::Io { .. } => "WeightsError",
        Error::NoAdapter { .. } | Error::DeviceRequest(_) => "NoAdapterError",
        Error::DeviceLost(_) | Error::OutOfMemory(_) | Error::Gpu(_) => "DeviceError",
        Error::Timeout { .. } => "TimeoutError",
        Error::Blocking { .. } => "Error",
    }
}

fn error_class<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyType>> {
    Ok(py
        .import("embodied_diffusion._errors")?
        .getattr(name)?
        .cast_into::<PyType>()?)
}

/// The Python exception for an engine error.
pub fn engine_error(e: Error) -> PyErr {
    let message = e.to_string();
    Python::attach(|py| match error_class(py, class_name(&e)) {
        Ok(class) => PyErr::from_type(class, message),
        // The package's Python half is missing (the extension imported on its own).
        Err(_) => PyRuntimeError::new_err(message),
    })
}

/// An argument of the wrong type: what was expected, and what came.
pub fn wrong_type(what: &str, expected: &str, got: &Bound<'_, PyAny>) -> PyErr {
    let got = got
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an object".into());
    PyTypeError::new_err(format!("{what} must be {expected}, got {got}"))
}

/// An argument of the right type and the wrong shape or value: an `InputError` (a
/// `ValueError`) that says what was expected.
pub fn bad_input(what: &str, detail: impl std::fmt::Display) -> PyErr {
    let message = format!("{what}: {detail}");
    Python::attach(|py| match error_class(py, "InputError") {
        Ok(class) => PyErr::from_type(class, message),
        Err(_) => PyValueError::new_err(message),
    })
}

/// `Result<T, embodied_diffusion::Error>` to `PyResult<T>`.
pub trait IntoPy<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for Result<T, Error> {
    fn py(self) -> PyResult<T> {
        self.map_err(engine_error)
    }
}
