//! The inverse-dynamics network as a Python object: parsed by the core, evaluated in Rust.

use std::sync::Arc;

use hopper_core::neural::Mlp;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::errors::to_pyerr;

/// The nets shipped with hopper: name -> the bytes of its weights file.
#[pyfunction]
pub fn shipped_nets(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let nets = PyDict::new(py);
    for (name, bytes) in hopper_core::neural::SHIPPED_NETS {
        nets.set_item(name, PyBytes::new(py, bytes))?;
    }
    Ok(nets)
}

/// A trained net read from the bytes of a hopper safetensors file (see `hopper.neural`).
#[pyclass(name = "Network", module = "hopper._core", frozen)]
pub struct PyNetwork {
    pub inner: Arc<Mlp>,
}

#[pymethods]
impl PyNetwork {
    #[new]
    fn new(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        let mlp = Mlp::from_safetensors(data).map_err(|e| to_pyerr(py, e))?;
        Ok(PyNetwork { inner: Arc::new(mlp) })
    }

    /// The net's output for each row of `inputs` (shape `(n, n_inputs)`, raw units).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        inputs: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let view = inputs.as_array();
        let n_in = self.inner.n_inputs();
        if view.ncols() != n_in {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "inputs: expected {n_in} columns ({}), got {}",
                self.input_names().join(", "),
                view.ncols()
            )));
        }
        // One row-major copy (the array may be strided), then the work without the GIL.
        let flat: Vec<f64> = view.iter().copied().collect();
        let net = Arc::clone(&self.inner);
        let out: Vec<f64> = py.detach(move || flat.chunks_exact(n_in).map(|r| net.predict(r)).collect());
        Ok(out.into_pyarray(py))
    }

    /// The names of the inputs, in order.
    #[getter]
    fn inputs(&self) -> Vec<&'static str> {
        self.input_names()
    }

    #[getter]
    fn control_variable(&self) -> String {
        self.inner.control_variable.clone()
    }

    /// Widths of the layers, inputs first (`[3, 15, 1]` for the paper's net).
    #[getter]
    fn layer_sizes(&self) -> Vec<usize> {
        let mut sizes = vec![self.inner.n_inputs()];
        sizes.extend(self.inner.layers.iter().map(|l| l.outputs()));
        sizes
    }

    #[getter]
    fn metadata(&self) -> std::collections::BTreeMap<String, String> {
        self.inner.metadata.clone()
    }

    /// The file form (safetensors bytes) of this net.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = self.inner.to_safetensors().map_err(|e| to_pyerr(py, e))?;
        Ok(PyBytes::new(py, &bytes))
    }
}

impl PyNetwork {
    fn input_names(&self) -> Vec<&'static str> {
        self.inner.inputs.iter().map(|f| f.name()).collect()
    }
}
