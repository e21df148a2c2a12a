//! `Params`: the parameter set as a Python object (immutable; `replace` makes a new one).

use hopper_core::params::{self, Change, ParamValue, FIELDS};
use hopper_core::{HopperError, Params};
use pyo3::exceptions::PyAttributeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyString};

use crate::errors::to_pyerr;

/// The robot's physical parameters. Build with `Params.default()`, `Params.preset(name)` or
/// `Params.from_toml(path)` (`Params.from_toml_str(text)`); `replace(**changes)` returns a changed copy.
#[pyclass(name = "Params", module = "hopper._core", frozen, eq, skip_from_py_object)]
#[derive(Clone, PartialEq)]
pub struct PyParams {
    pub inner: Params,
}

fn value_to_py<'py>(py: Python<'py>, value: ParamValue) -> Bound<'py, PyAny> {
    match value {
        ParamValue::Float(v) => PyFloat::new(py, v).into_any(),
        ParamValue::Choice(c) => PyString::new(py, c).into_any(),
    }
}

#[pymethods]
impl PyParams {
    /// The calibrated parameter set.
    #[staticmethod]
    fn default(py: Python<'_>) -> PyResult<Self> {
        Self::preset(py, "default")
    }

    /// A shipped parameter set by name (`default`, `paper`).
    #[staticmethod]
    fn preset(py: Python<'_>, name: &str) -> PyResult<Self> {
        Params::preset(name)
            .map(|inner| PyParams { inner })
            .map_err(|e| to_pyerr(py, e))
    }

    /// Parses the text of a TOML parameter file (`base = "preset"` plus changed fields).
    #[staticmethod]
    fn from_toml_str(py: Python<'_>, text: &str) -> PyResult<Self> {
        Params::from_toml_str(text)
            .map(|inner| PyParams { inner })
            .map_err(|e| to_pyerr(py, e))
    }

    /// Reads a TOML parameter file (`base = "preset"` plus changed fields).
    #[staticmethod]
    fn from_toml(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        // OSError(errno, message, filename) is the subclass for its errno (FileNotFoundError,
        // PermissionError, ...), with `errno` and `filename` set.
        let bytes = std::fs::read(&path).map_err(|e| {
            let errno = e.raw_os_error().unwrap_or(0);
            let text = e.to_string();
            let message = text
                .strip_suffix(&format!(" (os error {errno})"))
                .unwrap_or(&text);
            let filename = path.display().to_string();
            pyo3::exceptions::PyOSError::new_err((errno, message.to_string(), filename))
        })?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let reason = format!(
                "not UTF-8 text: byte {} ({})",
                e.utf8_error().valid_up_to(),
                path.display()
            );
            to_pyerr(
                py,
                HopperError::InvalidParameter {
                    name: "toml".into(),
                    reason,
                },
            )
        })?;
        // The error names the file as well as the field: a run may read several.
        Params::from_toml_str(&text)
            .map(|inner| PyParams { inner })
            .map_err(|e| match e {
                HopperError::InvalidParameter { name, reason } => HopperError::InvalidParameter {
                    name,
                    reason: format!("{} ({})", reason, path.display()),
                },
                other => other,
            })
            .map_err(|e| to_pyerr(py, e))
    }

    /// The TOML text of a shipped preset, comments included.
    #[staticmethod]
    fn preset_toml(py: Python<'_>, name: &str) -> PyResult<&'static str> {
        params::preset_toml(name).map_err(|e| to_pyerr(py, e))
    }

    /// A copy with the given fields changed; an unknown name or a bad value raises
    /// `ParameterError` (a `ValueError`) naming the field.
    #[pyo3(signature = (**changes))]
    fn replace(&self, py: Python<'_>, changes: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut names: Vec<String> = Vec::new();
        let mut values: Vec<Result<f64, String>> = Vec::new();
        if let Some(changes) = changes {
            for (key, value) in changes.iter() {
                let name: String = key.extract()?;
                // A real number (numpy's scalars too, through `__float__`), or a choice's name;
                // a bool (Python's or NumPy's) is neither, though Python counts it as an int.
                let number = (!crate::control::is_bool(&value)?)
                    .then(|| value.extract::<f64>().ok())
                    .flatten();
                let parsed = if value.is_instance_of::<PyString>() {
                    Err(value.extract::<String>()?)
                } else if let Some(number) = number {
                    Ok(number)
                } else {
                    let kind = value.get_type().name()?;
                    return Err(to_pyerr(
                        py,
                        hopper_core::HopperError::InvalidParameter {
                            name,
                            reason: format!("expects a number or a choice name, got {kind}"),
                        },
                    ));
                };
                names.push(name);
                values.push(parsed);
            }
        }
        let changes: Vec<(&str, Change<'_>)> = names
            .iter()
            .zip(&values)
            .map(|(n, v)| {
                let change = match v {
                    Ok(number) => Change::Number(*number),
                    Err(choice) => Change::Choice(choice),
                };
                (n.as_str(), change)
            })
            .collect();
        self.inner
            .with_changes(&changes)
            .map(|inner| PyParams { inner })
            .map_err(|e| to_pyerr(py, e))
    }

    /// Every parameter as a dict name -> float (or str for the choices), in file order.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, value) in self.inner.values() {
            dict.set_item(name, value_to_py(py, value))?;
        }
        Ok(dict)
    }

    /// The complete set as TOML text.
    fn to_toml(&self) -> String {
        self.inner.to_toml_string()
    }

    /// Pickling (and `copy`) by the TOML text, which round-trips every value exactly.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        Ok((
            slf.get_type().getattr("from_toml_str")?,
            (slf.borrow().inner.to_toml_string(),),
        ))
    }

    fn __copy__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf // immutable: a copy is the object itself
    }

    fn __deepcopy__<'py>(slf: PyRef<'py, Self>, _memo: &Bound<'py, PyAny>) -> PyRef<'py, Self> {
        slf
    }

    fn __getattr__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        self.inner
            .get(name)
            .map(|v| value_to_py(py, v))
            .map_err(|_| PyAttributeError::new_err(format!("Params has no parameter {name:?}")))
    }

    fn __dir__(&self) -> Vec<&'static str> {
        params::names()
    }

    fn __repr__(&self) -> String {
        let fields: Vec<String> = self
            .inner
            .values()
            .into_iter()
            .map(|(n, v)| match v {
                ParamValue::Float(f) => format!("{n}={f:?}"),
                ParamValue::Choice(c) => format!("{n}={c:?}"),
            })
            .collect();
        format!("Params({})", fields.join(", "))
    }
}

/// Names of the shipped presets.
#[pyfunction]
pub fn preset_names() -> Vec<&'static str> {
    params::preset_names()
}

/// Description of every numeric parameter: name, unit, paper symbol, doc, physical range.
#[pyfunction]
pub fn param_fields<'py>(py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
    FIELDS
        .iter()
        .map(|f| {
            let d = PyDict::new(py);
            d.set_item("name", f.name)?;
            d.set_item("unit", f.unit)?;
            d.set_item("paper_symbol", f.paper_symbol)?;
            d.set_item("doc", f.doc)?;
            d.set_item("min", f.min)?;
            d.set_item("max", f.max)?;
            d.set_item("min_inclusive", f.min_inclusive)?;
            d.set_item("max_inclusive", f.max_inclusive)?;
            Ok(d)
        })
        .collect()
}
