//! Many independent runs in parallel (rayon): same results, in the same order, for any thread count.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rayon::ThreadPool;

use crate::control::BuiltIn;
use crate::error::{HopperError, Result};
use crate::params::Params;
use crate::sim::{FixedControls, RunOptions, RunResult, Simulation};

/// How a run of a batch chooses its per-hop controls.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlSpec {
    /// A fixed control per hop (the last value repeats).
    Fixed(Vec<f64>),
    /// A built-in closed-loop controller (each run gets its own copy of the initial state).
    Closed(BuiltIn),
}

/// One run of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    pub params: Params,
    pub options: RunOptions,
    pub hops: usize,
    pub control: ControlSpec,
}

/// Runs one job (a run that was cancelled before it started reports `Interrupted`).
pub fn run_job(job: &Job, cancel: Option<&AtomicBool>) -> Result<RunResult> {
    if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
        return Err(HopperError::Interrupted { t: 0.0, hops_done: 0 });
    }
    let mut sim = Simulation::new(&job.params, job.options.clone())?;
    let mut controller = match &job.control {
        ControlSpec::Fixed(values) => BuiltIn::Fixed(FixedControls(values.clone())),
        ControlSpec::Closed(c) => c.clone(),
    };
    sim.run(job.hops, &mut controller, cancel)
}

/// Runs every job on the current rayon pool; results come back in job order, each run being
/// independent and deterministic, so they are identical whatever the number of threads.
pub fn run_batch(jobs: &[Job], cancel: Option<&AtomicBool>) -> Vec<Result<RunResult>> {
    jobs.par_iter().map(|job| run_job(job, cancel)).collect()
}

/// [`run_batch`] on a pool of `threads` threads (0: rayon's default, one per core).
pub fn run_batch_on(
    jobs: &[Job],
    threads: usize,
    cancel: Option<&AtomicBool>,
) -> Result<Vec<Result<RunResult>>> {
    Ok(pool(threads)?.install(|| run_batch(jobs, cancel)))
}

/// The most threads a pool may be asked for (a pool of millions would take minutes to spawn).
pub const MAX_THREADS: usize = 1024;

/// Distinct thread counts whose pools are kept; asked for another, the cache starts afresh
/// (pools in use live on in their callers' handles).
const KEPT_POOLS: usize = 8;

/// The process's rayon pool of `threads` threads (at most [`MAX_THREADS`]; 0: rayon's default,
/// `RAYON_NUM_THREADS` or one per core), built on first use and kept: building one costs about 100 us, more than a hop, and
/// environments step robots a hop per call. A forked child (whose copy of the parent's pools
/// has no threads) builds its own.
pub fn pool(threads: usize) -> Result<Arc<ThreadPool>> {
    if threads > MAX_THREADS {
        return Err(HopperError::invalid(
            "threads",
            format!("must be at most {MAX_THREADS}, got {threads}"),
        ));
    }
    type Pools = (u32, HashMap<usize, Arc<ThreadPool>>);
    static POOLS: OnceLock<Mutex<Pools>> = OnceLock::new();
    let pid = std::process::id();
    let mut pools = POOLS
        .get_or_init(|| Mutex::new((pid, HashMap::new())))
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if pools.0 != pid {
        // Dropping the parent's pools here could wait on threads that do not exist in a child.
        std::mem::forget(std::mem::take(&mut pools.1));
        pools.0 = pid;
    }
    if let Some(pool) = pools.1.get(&threads) {
        return Ok(Arc::clone(pool));
    }
    if pools.1.len() >= KEPT_POOLS {
        pools.1.clear();
    }
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| HopperError::invalid("threads", e.to_string()))?,
    );
    pools.1.insert(threads, Arc::clone(&pool));
    Ok(pool)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{HopController, Law, Schedule};

    #[test]
    fn pools_are_built_once_per_thread_count() {
        let (a, b) = (pool(2).unwrap(), pool(2).unwrap());
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(a.current_num_threads(), 2);
        assert!(!Arc::ptr_eq(&a, &pool(1).unwrap()));
        assert!(matches!(
            pool(MAX_THREADS + 1),
            Err(HopperError::InvalidParameter { name, .. }) if name == "threads"
        ));
    }

    fn jobs() -> Vec<Job> {
        let base = Params::default();
        (0..12)
            .map(|i| {
                let mut params = base.clone();
                params.body_mass_kg *= 1.0 + 0.02 * i as f64;
                let control = if i % 2 == 0 {
                    ControlSpec::Fixed(vec![0.12 + 0.002 * i as f64])
                } else {
                    let law = Law::Incremental { kp: 0.3, kd: 0.2 };
                    let c =
                        HopController::new(law, Schedule::constant(0.2).unwrap(), -1.0, 0.14, (0.12, 0.145));
                    ControlSpec::Closed(c.unwrap().into())
                };
                Job {
                    params,
                    options: RunOptions::default(),
                    hops: 6,
                    control,
                }
            })
            .collect()
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let jobs = jobs();
        let one = run_batch_on(&jobs, 1, None).unwrap();
        let two = run_batch_on(&jobs, 2, None).unwrap();
        let serial: Vec<_> = jobs.iter().map(|j| run_job(j, None)).collect();
        // Bit for bit (the Debug form prints every digit, and NaN set-points compare equal).
        assert_eq!(format!("{one:?}"), format!("{two:?}"));
        assert_eq!(format!("{one:?}"), format!("{serial:?}"));
        assert!(one.iter().all(|r| r.as_ref().is_ok_and(|r| r.hops.len() == 6)));
    }

    #[test]
    fn a_raised_cancel_flag_stops_the_batch() {
        let cancel = AtomicBool::new(true);
        let results = run_batch_on(&jobs(), 2, Some(&cancel)).unwrap();
        assert!(results
            .iter()
            .all(|r| matches!(r, Err(HopperError::Interrupted { .. }))));
    }
}
