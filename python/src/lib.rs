//! `embodied_diffusion._native`: the engine, its predictions and plans, and the Navigator,
//! with numpy arrays in and out. The Python package (`embodied_diffusion/__init__.py`) adds
//! the exception classes and the asyncio helpers; `_native.pyi` documents every call.

mod arrays;
mod engine;
mod errors;
mod navigator;
mod sim;

use pyo3::prelude::*;
use pyo3::types::PyBytes;

/// The shipped weights file's bytes (what `Engine()` loads).
#[pyfunction]
fn shipped_weights(py: Python<'_>) -> Bound<'_, PyBytes> {
    PyBytes::new(py, engine::SHIPPED_WEIGHTS)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<engine::PyEngine>()?;
    m.add_class::<engine::PyPrediction>()?;
    m.add_class::<engine::PyPlan>()?;
    m.add_class::<navigator::PyNavigator>()?;
    m.add_class::<navigator::PyStep>()?;
    m.add_class::<navigator::PyVelocity>()?;
    m.add_function(wrap_pyfunction!(shipped_weights, m)?)?;
    m.add_submodule(&sim::module(m.py())?)?;
    Ok(())
}
