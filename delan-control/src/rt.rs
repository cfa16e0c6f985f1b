//! Real-time scheduling of the control thread. On a 2-core machine shared with the trainer
//! (and anything else), the default scheduler sometimes wakes the loop milliseconds late;
//! SCHED_FIFO makes the loop preempt everything of normal priority when its tick comes.
//! [`MemoryLock`] (mlockall) keeps the loop's memory resident and faults new mappings in when
//! they are made, [`Pinning`] gives the loop a CPU of its own (the trainer gets the rest), and
//! [`ThreadUsage`] and [`steal_seconds`] measure what is left: the loop thread's page faults
//! and preemptions, and the CPU time the hypervisor took from the VM.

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

/// Scheduling counters of the calling thread (getrusage RUSAGE_THREAD).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ThreadUsage {
    /// Page faults served without I/O.
    pub minor_faults: u64,
    /// Page faults that needed I/O.
    pub major_faults: u64,
    /// Times the thread gave up the CPU (sleeps).
    pub voluntary_switches: u64,
    /// Times the thread was preempted.
    pub involuntary_switches: u64,
    /// Time the thread was runnable but waited for its CPU (schedstat run_delay), ns: a late
    /// wake with no run delay happened below the guest's scheduler (a timer or a virtual CPU
    /// held up in the hypervisor, or interrupt work).
    #[serde(default)]
    pub run_delay_ns: u64,
}

/// run_delay of the calling thread from /proc/thread-self/schedstat, ns.
fn run_delay_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().nth(1)?.parse().ok()
}

impl ThreadUsage {
    /// The counters now (zeros where not available).
    pub fn now() -> Self {
        #[cfg(target_os = "linux")]
        // SAFETY: getrusage writes into the zeroed struct owned by this frame.
        unsafe {
            let mut ru: libc::rusage = std::mem::zeroed();
            if libc::getrusage(libc::RUSAGE_THREAD, &mut ru) == 0 {
                return Self {
                    minor_faults: ru.ru_minflt as u64,
                    major_faults: ru.ru_majflt as u64,
                    voluntary_switches: ru.ru_nvcsw as u64,
                    involuntary_switches: ru.ru_nivcsw as u64,
                    run_delay_ns: run_delay_ns().unwrap_or(0),
                };
            }
        }
        Self::default()
    }

    /// The counts since `earlier`.
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            minor_faults: self.minor_faults.saturating_sub(earlier.minor_faults),
            major_faults: self.major_faults.saturating_sub(earlier.major_faults),
            voluntary_switches: self
                .voluntary_switches
                .saturating_sub(earlier.voluntary_switches),
            involuntary_switches: self
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
            run_delay_ns: self.run_delay_ns.saturating_sub(earlier.run_delay_ns),
        }
    }

    /// Sum of two counts.
    pub fn add(&mut self, o: &Self) {
        self.minor_faults += o.minor_faults;
        self.major_faults += o.major_faults;
        self.voluntary_switches += o.voluntary_switches;
        self.involuntary_switches += o.involuntary_switches;
        self.run_delay_ns += o.run_delay_ns;
    }
}

/// All of the process's memory locked in RAM (mlockall(MCL_CURRENT | MCL_FUTURE)): present
/// pages stay, future ones are faulted in when mapped rather than when first touched.
/// Unlocked (munlockall) on drop.
pub struct MemoryLock(());

impl MemoryLock {
    /// `None` where not permitted (no CAP_IPC_LOCK and a small RLIMIT_MEMLOCK) or not Linux.
    pub fn try_new() -> Option<Self> {
        #[cfg(target_os = "linux")]
        // SAFETY: mlockall only changes the process's paging.
        unsafe {
            if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0 {
                return Some(Self(()));
            }
        }
        None
    }
}

impl Drop for MemoryLock {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        // SAFETY: as in try_new.
        unsafe {
            libc::munlockall();
        }
    }
}

/// CPUs this process may run on (sched_getaffinity), ascending; empty where unknown.
pub fn allowed_cpus() -> Vec<usize> {
    #[cfg(target_os = "linux")]
    // SAFETY: the cpu_set_t is plain data owned by this frame.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
            return (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect();
        }
    }
    Vec::new()
}

/// Restricts thread `thread` (the calling one if `None`) to `cpus`; false if refused.
#[cfg(target_os = "linux")]
pub fn pin(thread: Option<libc::pthread_t>, cpus: &[usize]) -> bool {
    // SAFETY: the cpu_set_t is plain data owned by this frame; `thread` is a live thread
    // (the caller's, or one whose JoinHandle the caller holds).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        let t = thread.unwrap_or_else(|| libc::pthread_self());
        libc::pthread_setaffinity_np(t, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// CPU time the hypervisor took from this VM's virtual CPUs so far ("steal" of /proc/stat),
/// seconds, at the kernel's 10 ms resolution: of CPU `cpu`, or of all CPUs with `None`;
/// `None` where not available.
pub fn steal_seconds(cpu: Option<usize>) -> Option<f64> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let name = match cpu {
        Some(c) => format!("cpu{c}"),
        None => "cpu".to_string(),
    };
    let line = text
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name.as_str()))?;
    let ticks: u64 = line.split_whitespace().nth(8)?.parse().ok()?;
    #[cfg(target_os = "linux")]
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    #[cfg(not(target_os = "linux"))]
    let hz = 100.0;
    Some(ticks as f64 / hz)
}

/// The realtime loop (the calling thread) pinned to one CPU and the trainer to the others;
/// the loop's previous CPU set is restored on drop.
pub struct Pinning {
    /// The loop's CPU.
    pub loop_cpu: usize,
    previous: Vec<usize>,
}

impl Pinning {
    /// Pins the calling thread to the last allowed CPU and `trainer`'s thread to the rest;
    /// `None` with fewer than two CPUs, where refused, or not Linux.
    pub fn loop_and_trainer(trainer: Option<&crate::online::TrainerHandle>) -> Option<Self> {
        #[cfg(target_os = "linux")]
        {
            let cpus = allowed_cpus();
            let (&loop_cpu, rest) = cpus.split_last()?;
            if rest.is_empty() || !pin(None, &[loop_cpu]) {
                return None;
            }
            if let Some(t) = trainer.and_then(|t| t.pthread()) {
                // Best effort: a trainer on every CPU still works, it only competes.
                pin(Some(t), rest);
            }
            Some(Self {
                loop_cpu,
                previous: cpus,
            })
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = trainer;
            None
        }
    }
}

impl Drop for Pinning {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        pin(None, &self.previous);
    }
}

/// CLOCK_MONOTONIC now, s (the clock `Instant` reads on Linux): a time base shared by
/// processes, so a loop's overruns and a [`WakeProbe`] in another process can be lined up.
pub fn monotonic_seconds() -> f64 {
    #[cfg(target_os = "linux")]
    // SAFETY: clock_gettime writes into the timespec owned by this frame.
    unsafe {
        let mut ts: libc::timespec = std::mem::zeroed();
        if libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

/// What a [`WakeProbe`] measured.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProbeReport {
    /// How late each wake came after its tick, ns.
    pub lateness_ns: Vec<u32>,
    /// Of each wake, the time the probe spent runnable but waiting for its CPU since the
    /// previous wake (schedstat run_delay), ns: lateness without run delay happened below
    /// the guest's scheduler (the virtual CPU not running, or interrupts held off).
    #[serde(default)]
    pub run_delay_ns: Vec<u32>,
    /// CLOCK_MONOTONIC of the first tick, s.
    pub start_s: f64,
    /// The probe's period, ns (tick k is at start_s + k period).
    pub period_ns: u64,
    /// Whether the probe ran under SCHED_FIFO, and on which CPU it was pinned.
    pub fifo: bool,
    pub cpu: Option<usize>,
}

impl ProbeReport {
    /// The wakes later than `threshold_ns`: (CLOCK_MONOTONIC of the tick in s, lateness ns,
    /// run delay ns).
    pub fn late(&self, threshold_ns: u32) -> Vec<(f64, u32, u32)> {
        self.lateness_ns
            .iter()
            .enumerate()
            .filter(|(_, l)| **l > threshold_ns)
            .map(|(k, l)| {
                (
                    self.start_s + k as f64 * self.period_ns as f64 * 1e-9,
                    *l,
                    self.run_delay_ns.get(k).copied().unwrap_or(0),
                )
            })
            .collect()
    }
}

/// A plain thread that does nothing but sleep to absolute ticks (clock_nanosleep,
/// TIMER_ABSTIME) and record how late each wake came: the wake latency this machine gives any
/// sleeping thread, measured beside the control loop to tell the loop's own delays (compute,
/// locks, faults) from the scheduler's and the hypervisor's.
pub struct WakeProbe {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<ProbeReport>,
}

impl WakeProbe {
    /// Starts the probe with `period`, for at most `max_ticks` ticks (preallocated and
    /// page-faulted before the first one), pinned to `cpu` and under SCHED_FIFO at
    /// `fifo_priority` where given and permitted.
    pub fn spawn(
        period: std::time::Duration,
        max_ticks: usize,
        cpu: Option<usize>,
        fifo_priority: Option<i32>,
    ) -> std::io::Result<Self> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("wake-probe".into())
            .spawn(move || {
                #[cfg(target_os = "linux")]
                let cpu = cpu.filter(|c| pin(None, &[*c]));
                #[cfg(not(target_os = "linux"))]
                let cpu: Option<usize> = None;
                let fifo = fifo_priority.and_then(FifoGuard::try_new);
                let fifo_ok = fifo.is_some();
                let mut lateness: Vec<u32> = vec![1; max_ticks];
                lateness.clear();
                let mut delays: Vec<u32> = vec![1; max_ticks];
                delays.clear();
                let mut delay0 = run_delay_ns().unwrap_or(0);
                let period_ns = period.as_nanos().max(1) as u64;
                let start = std::time::Instant::now() + period;
                let start_s = monotonic_seconds() + period.as_secs_f64();
                let mut k = 0u32;
                while lateness.len() < max_ticks && !flag.load(Ordering::Relaxed) {
                    k += 1;
                    let tick = start + period * (k - 1);
                    sleep_until(tick);
                    let late = std::time::Instant::now().saturating_duration_since(tick);
                    lateness.push(late.as_nanos().min(u32::MAX as u128) as u32);
                    let delay = run_delay_ns().unwrap_or(delay0);
                    delays.push(delay.saturating_sub(delay0).min(u32::MAX as u64) as u32);
                    delay0 = delay;
                }
                drop(fifo);
                ProbeReport {
                    lateness_ns: lateness,
                    run_delay_ns: delays,
                    start_s,
                    period_ns,
                    fifo: fifo_ok,
                    cpu,
                }
            })?;
        Ok(Self { stop, handle })
    }

    /// Stops the probe and returns what it measured.
    pub fn finish(self) -> ProbeReport {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.handle.join().unwrap_or_default()
    }
}

/// Sleeps until `deadline` on CLOCK_MONOTONIC with an absolute timeout (no drift, no spin).
fn sleep_until(deadline: std::time::Instant) {
    #[cfg(target_os = "linux")]
    {
        let now = std::time::Instant::now();
        let Some(left) = deadline.checked_duration_since(now) else {
            return;
        };
        let t = monotonic_seconds() + left.as_secs_f64();
        let ts = libc::timespec {
            tv_sec: t.floor() as libc::time_t,
            tv_nsec: ((t - t.floor()) * 1e9) as libc::c_long,
        };
        // SAFETY: ts is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        unsafe {
            while libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            ) == libc::EINTR
            {}
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        if let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
            std::thread::sleep(left);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_probe_wakes_once_per_period_and_lines_up_with_the_monotonic_clock() {
        let t0 = monotonic_seconds();
        let p = WakeProbe::spawn(Duration::from_millis(2), 50, None, None).unwrap();
        std::thread::sleep(Duration::from_millis(150));
        let r = p.finish();
        // 50 ticks of 2 ms fit in 150 ms: the tick cap ends the probe, not the stop.
        assert_eq!(r.lateness_ns.len(), 50);
        assert_eq!(r.run_delay_ns.len(), 50);
        assert_eq!(r.period_ns, 2_000_000);
        assert!(
            r.start_s > t0 && r.start_s < t0 + 0.05,
            "{} {t0}",
            r.start_s
        );
        // Every wake is at or after its tick (lateness is measured, never negative) and a
        // sleeping thread on an idle CPU wakes well within its period most of the time.
        let mut v = r.lateness_ns.clone();
        v.sort_unstable();
        assert!(v[25] < 2_000_000, "{v:?}");
        let late = r.late(0);
        assert!(late.windows(2).all(|w| w[1].0 > w[0].0));
    }
}
