//! Real-time scheduling of the control thread. On a 2-core machine shared with the trainer
//! (and anything else), the default scheduler sometimes wakes the loop milliseconds late;
//! SCHED_FIFO makes the loop preempt everything of normal priority when its tick comes.

/// The calling thread's previous scheduling, restored on drop.
pub struct FifoGuard {
    #[cfg(target_os = "linux")]
    previous: (libc::c_int, libc::sched_param),
}

impl FifoGuard {
    /// Puts the calling thread under SCHED_FIFO at `priority` (1..=99); `None` where that is
    /// not permitted (no CAP_SYS_NICE) or not Linux. Threads spawned later inherit it, so
    /// spawn the trainer first.
    pub fn try_new(priority: i32) -> Option<Self> {
        #[cfg(target_os = "linux")]
        // SAFETY: pthread_self is always valid for the calling thread, and the param
        // structs are plain data owned by this frame.
        unsafe {
            let me = libc::pthread_self();
            let mut policy: libc::c_int = 0;
            let mut param: libc::sched_param = std::mem::zeroed();
            if libc::pthread_getschedparam(me, &mut policy, &mut param) != 0 {
                return None;
            }
            let mut fifo: libc::sched_param = std::mem::zeroed();
            fifo.sched_priority = priority.clamp(1, 99);
            if libc::pthread_setschedparam(me, libc::SCHED_FIFO, &fifo) != 0 {
                return None;
            }
            Some(Self {
                previous: (policy, param),
            })
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = priority;
            None
        }
    }
}

impl Drop for FifoGuard {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        // SAFETY: as in try_new; restoring the scheduling read there.
        unsafe {
            libc::pthread_setschedparam(libc::pthread_self(), self.previous.0, &self.previous.1);
        }
    }
}
