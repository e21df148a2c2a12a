//! Python bindings of hopper-core: thin wrappers, inputs validated while attached, work detached.

mod batch;
mod control;
mod errors;
mod hil;
mod interrupt;
mod neural;
mod params;
mod protocol;
mod replay;
mod run;
mod stepper;

use pyo3::prelude::*;

/// The private extension module `hopper._core`; the public API is the `hopper` package.
#[pymodule]
mod _core {
    use pyo3::prelude::*;

    #[pymodule_export]
    use super::batch::simulate_batch;
    #[pymodule_export]
    use super::control::{check_law, check_rls, check_sensors, settling_hop};
    #[pymodule_export]
    use super::hil::PyHopLaw;
    #[pymodule_export]
    use super::neural::{shipped_nets, PyNetwork};
    #[pymodule_export]
    use super::params::{param_fields, preset_names, PyParams};
    #[pymodule_export]
    use super::protocol::{decode_message, encode_frame, encode_message, PyFrameDecoder};
    #[pymodule_export]
    use super::replay::{record_experiment, replay};
    #[pymodule_export]
    use super::run::simulate;
    #[pymodule_export]
    use super::stepper::{hop_many, PySimulator};

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        m.add("stepping_loop", hopper_core::sim::stepping_loop())?;
        m.add("MAX_THREADS", hopper_core::sweep::MAX_THREADS)?;
        Ok(())
    }
}
