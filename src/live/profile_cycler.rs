//! The profile cycler thread (`adamesh live --cycle-profiles`): switches profiles on a timer, binding each one
//! off the inference thread and handing it over the pipeline's bounded profile queue.

use crate::error::Error;
use crate::pipeline::{Pipeline, ProfileSwitch};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const THREAD: &str = "adamesh-profiles";

/// How often the thread checks `stop` while it waits for the next switch.
const POLL: Duration = Duration::from_millis(20);

/// Starts the cycler: every `period` the next of `paths` (round robin) is bound for `pipeline`'s models and sent;
/// a profile that does not bind, or a full queue, skips that switch with a log line. Ends when `stop` is set.
pub fn spawn_profile_cycler(
    pipeline: &Pipeline,
    paths: Vec<PathBuf>,
    period: Duration,
    threads: usize,
    stop: Arc<AtomicBool>,
) -> Result<(), Error> {
    let sender = pipeline.profile_sender();
    let target = pipeline.profile_target(threads);
    std::thread::Builder::new()
        .name(THREAD.into())
        .spawn(move || {
            let mut next = 0usize;
            let mut due = Instant::now() + period;
            while !stop.load(Ordering::SeqCst) {
                if Instant::now() < due {
                    std::thread::sleep(POLL);
                    continue;
                }
                due += period;
                let path = &paths[next % paths.len()];
                next += 1;
                match target.bind(path) {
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
    Ok(())
}
