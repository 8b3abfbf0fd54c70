//! The profile cycler thread (`adamesh live --cycle-profiles`): switches profiles on a timer, binding each one
//! off the inference thread and handing it over the pipeline's bounded profile queue.
//!
//! The run owns the thread ([`ProfileCycler`]) and joins it before it returns its report, so a profile load
//! still in flight when the run stops can neither outlive the run (and be torn down with ONNX Runtime at process
//! exit, which logged an exception after the output was written) nor log anything: once `stop` is set, the
//! outcome of a late load is dropped silently.

use crate::error::Error;
use crate::pipeline::{Pipeline, ProfileSwitch};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const THREAD: &str = "adamesh-profiles";

/// How often the thread checks `stop` while it waits for the next switch.
const POLL: Duration = Duration::from_millis(20);

/// The running cycler thread. [`ProfileCycler::stop_and_join`] ends it; dropping it does the same (on every
/// early return of the run).
pub struct ProfileCycler {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl ProfileCycler {
    /// Sets `stop` and waits for the thread to end (at most the profile load in flight).
    pub fn stop_and_join(mut self) -> Result<(), Error> {
        self.join()
    }

    fn join(&mut self) -> Result<(), Error> {
        self.stop.store(true, Ordering::SeqCst);
        match self.handle.take() {
            Some(h) => h.join().map_err(|p| Error::panicked(THREAD, p.as_ref())),
            None => Ok(()),
        }
    }
}

impl Drop for ProfileCycler {
    fn drop(&mut self) {
        if let Err(e) = self.join() {
            log::error!("{}", crate::error::chain(&e));
        }
    }
}

/// Starts the cycler: every `period` the next of `paths` (round robin) is bound for `pipeline`'s models and sent;
/// a profile that does not bind, or a full queue, skips that switch with a log line. Ends when `stop` is set
/// (checked between steps; a load finishing after it is dropped without a word).
pub fn spawn_profile_cycler(
    pipeline: &Pipeline,
    paths: Vec<PathBuf>,
    period: Duration,
    threads: usize,
    stop: Arc<AtomicBool>,
) -> Result<ProfileCycler, Error> {
    let sender = pipeline.profile_sender();
    let target = pipeline.profile_target(threads);
    let stopped = stop.clone();
    let handle = std::thread::Builder::new()
        .name(THREAD.into())
        .spawn(move || {
            let mut next = 0usize;
            let mut due = Instant::now() + period;
            while !stopped.load(Ordering::SeqCst) {
                if Instant::now() < due {
                    std::thread::sleep(POLL);
                    continue;
                }
                due += period;
                let path = &paths[next % paths.len()];
                next += 1;
                let bound = target.bind(path);
                if stopped.load(Ordering::SeqCst) {
                    break;
                }
                match bound {
                    Ok(bound) => {
                        let name = bound.name.clone();
                        match sender.try_send(ProfileSwitch::from(bound)) {
                            Ok(()) => {
                                log::info!("switching to profile {name} ({})", path.display())
                            }
                            Err(_) => {
                                log::warn!("profile {name}: a switch is still pending; skipped")
                            }
                        }
                    }
                    Err(e) => log::warn!("profile switch skipped: {}", crate::error::chain(&e)),
                }
            }
        })
        .map_err(|e| Error::spawn(THREAD, e))?;
    Ok(ProfileCycler {
        stop,
        handle: Some(handle),
    })
}
