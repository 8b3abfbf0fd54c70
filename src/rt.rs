//! Thread priority for the frame scheduler: a realtime (SCHED_FIFO) priority where the OS grants it, so frames
//! leave on time even when the other core is busy. Refusal is not an error: the scheduler then runs at normal
//! priority and says so once.

/// Tries to give the calling thread SCHED_FIFO at `priority` (1..=99). Returns whether it was granted.
pub fn try_realtime(priority: i32) -> bool {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: priority.clamp(1, 99),
        };
        // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param for the call's duration.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        rc == 0
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = priority;
        false
    }
}

/// Returns the calling thread to normal (SCHED_OTHER) scheduling.
pub fn normal() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: as above.
        unsafe {
            libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn request_and_restore_do_not_fail_the_thread() {
        std::thread::spawn(|| {
            let _granted = super::try_realtime(10);
            super::normal();
        })
        .join()
        .unwrap();
    }
}
