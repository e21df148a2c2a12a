//! Long work off the interpreter: it runs on a worker thread while this one watches for Ctrl-C.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use pyo3::prelude::*;

/// How often the waiting thread runs the interpreter's signal handlers.
const SIGNAL_CHECK: Duration = Duration::from_millis(20);

/// Runs `work` detached on a scoped worker thread; the calling (main) thread checks for
/// Ctrl-C every 20 ms and raises `cancel` when it comes, which the stepping loops read every 64
/// steps. Use it for every call that can run long: Python delivers signals to the main thread
/// only, so a check from inside the work (a hop boundary, a Python controller) would miss a
/// Ctrl-C during one long hop. The work's own result is returned; the caller turns a raised
/// `cancel` into `InterruptedRun`.
pub fn detached_with_ctrl_c<T: Send>(
    py: Python<'_>,
    cancel: &AtomicBool,
    work: impl FnOnce() -> T + Send,
) -> T {
    py.detach(|| {
        std::thread::scope(|scope| {
            let (done, finished) = mpsc::channel::<()>();
            let worker = scope.spawn(move || {
                let out = work();
                let _ = done.send(());
                out
            });
            loop {
                match finished.recv_timeout(SIGNAL_CHECK) {
                    Ok(()) | Err(RecvTimeoutError::Disconnected) => break,
                    Err(RecvTimeoutError::Timeout) => {
                        if !cancel.load(Ordering::Relaxed) && Python::attach(|py| py.check_signals()).is_err()
                        {
                            cancel.store(true, Ordering::Relaxed);
                        }
                    }
                }
            }
            worker
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        })
    })
}
