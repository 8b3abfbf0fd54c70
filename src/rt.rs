//! Thread priority for the frame scheduler: a realtime priority where the OS grants it, so frames leave on time
//! even when the other core is busy. Refusal is not an error: the scheduler then runs at normal priority and
//! says so once.
//!
//! How it is asked for:
//! - Linux: SCHED_FIFO at the configured priority directly (root, `CAP_SYS_NICE` or an `RLIMIT_RTPRIO`
//!   limit); if that is refused, RtKit over D-Bus (the desktop's realtime broker, which picks its own
//!   priority, 10 capped by RtKit's maximum, and needs an `RLIMIT_RTTIME` budget: 200 ms here, capped by
//!   the system's hard limit).
//! - macOS: a Mach time-constraint policy; Windows: MMCSS ("Pro Audio"). Both via `audio_thread_priority`,
//!   where the priority number has no meaning (the OS decides).

use std::cell::RefCell;

/// How the calling thread was promoted, to undo exactly that in [`normal`].
enum Promotion {
    #[cfg(target_os = "linux")]
    Fifo,
    Broker(audio_thread_priority::RtPriorityHandle),
}

thread_local! {
    static PROMOTED: RefCell<Option<Promotion>> = const { RefCell::new(None) };
}

/// The scheduler's budget as `audio_thread_priority` counts it: 200 "frames" at 1 kHz, i.e. up to 200 ms of
/// CPU without blocking (the scheduler sleeps every few milliseconds; RtKit's default cap is 200 ms).
const BROKER_FRAMES: u32 = 200;
const BROKER_RATE_HZ: u32 = 1000;

#[cfg(target_os = "linux")]
fn fifo(priority: i32) -> bool {
    let param = libc::sched_param {
        sched_priority: priority.clamp(1, 99),
    };
    // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param for the call's duration.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    rc == 0
}

/// Tries to give the calling thread a realtime priority (`priority` 1..=99 where the OS takes a number, see
/// the module docs). Returns whether it was granted.
pub fn try_realtime(priority: i32) -> bool {
    #[cfg(target_os = "linux")]
    if fifo(priority) {
        PROMOTED.with(|p| *p.borrow_mut() = Some(Promotion::Fifo));
        return true;
    }
    #[cfg(not(target_os = "linux"))]
    let _ = priority;
    match audio_thread_priority::promote_current_thread_to_real_time(BROKER_FRAMES, BROKER_RATE_HZ)
    {
        Ok(handle) => {
            PROMOTED.with(|p| *p.borrow_mut() = Some(Promotion::Broker(handle)));
            true
        }
        Err(e) => {
            log::debug!("realtime priority refused: {e}");
            false
        }
    }
}

/// Returns the calling thread to normal scheduling (what it had before [`try_realtime`]; on Linux
/// SCHED_OTHER when it was not promoted here).
pub fn normal() {
    match PROMOTED.with(|p| p.borrow_mut().take()) {
        Some(Promotion::Broker(handle)) => {
            if let Err(e) = audio_thread_priority::demote_current_thread_from_real_time(handle) {
                log::debug!("could not restore normal priority: {e}");
            }
        }
        #[cfg(target_os = "linux")]
        Some(Promotion::Fifo) | None => {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `fifo`.
            unsafe {
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
            }
        }
        #[cfg(not(target_os = "linux"))]
        None => {}
    }
}

/// Sets the calling thread's niceness (Linux; threads it creates afterwards inherit it): a render thread that
/// must yield the CPU to the inference. Raising the niceness needs no privilege.
pub fn set_thread_nice(nice: i32) -> Result<(), std::io::Error> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid has no preconditions; setpriority on our own thread id only changes its niceness.
        let r = unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            libc::setpriority(libc::PRIO_PROCESS, tid, nice)
        };
        if r != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = nice;
        Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "thread niceness is only set on Linux",
        ))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn request_and_restore_do_not_fail_the_thread() {
        std::thread::spawn(|| {
            let granted = super::try_realtime(10);
            assert_eq!(
                granted,
                super::PROMOTED.with(|p| p.borrow().is_some()),
                "a grant is remembered, a refusal is not"
            );
            super::normal();
            assert!(super::PROMOTED.with(|p| p.borrow().is_none()));
            #[cfg(target_os = "linux")]
            {
                // SAFETY: plain query of the calling thread's policy.
                let policy = unsafe { libc::sched_getscheduler(0) };
                assert_eq!(policy, libc::SCHED_OTHER);
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn a_thread_can_raise_its_own_niceness() {
        std::thread::spawn(|| {
            super::set_thread_nice(5).expect("raising niceness needs no privilege");
            // SAFETY: as in set_thread_nice.
            let now = unsafe {
                libc::getpriority(
                    libc::PRIO_PROCESS,
                    libc::syscall(libc::SYS_gettid) as libc::id_t,
                )
            };
            assert!(now >= 5, "niceness {now}");
        })
        .join()
        .expect("joins");
    }
}
