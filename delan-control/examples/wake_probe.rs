//! Wake latency of a plain sleeping thread, to run beside `delan online --clock realtime`:
//! tells the control loop's own delays from the scheduler's and the hypervisor's.
//!
//! `cargo run --release -p delan-control --example wake_probe -- SECONDS [CPU] [PERIOD_US]
//! [FIFO_PRIORITY]` sleeps to absolute ticks of PERIOD_US (default 1000) for SECONDS, pinned
//! to CPU (default: none) under SCHED_FIFO at FIFO_PRIORITY (default 90, above the loop's 80,
//! so the loop does not delay it; 0: normal scheduling), and prints JSON: the lateness
//! percentiles, a log2 histogram, every wake later than 200 us with its CLOCK_MONOTONIC tick
//! (the clock of `delan online`'s `overruns[].tick_s`) and the run-queue wait (schedstat
//! run_delay) before it, and the steal time of the CPU (or of all CPUs) over the run. A late
//! wake without run delay was held up below the guest's scheduler (the virtual CPU did not
//! run, or interrupts were off); with run delay, by another task's kernel code on that CPU
//! (this kernel runs with preemption "none").
use delan_control::metrics::LatencyStats;
use delan_control::rt::{steal_seconds, WakeProbe};
use std::time::Duration;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize| args.get(i).and_then(|s| s.parse::<f64>().ok());
    let seconds = arg(0).unwrap_or(10.0);
    let cpu = arg(1).map(|c| c as usize);
    let period_us = arg(2).unwrap_or(1000.0).max(10.0);
    let fifo = match arg(3).unwrap_or(90.0) as i32 {
        0 => None,
        p => Some(p),
    };
    let period = Duration::from_secs_f64(period_us * 1e-6);
    let ticks = (seconds / period.as_secs_f64()).ceil() as usize;
    let steal0 = steal_seconds(cpu);
    let probe = WakeProbe::spawn(period, ticks, cpu, fifo).expect("spawn the probe thread");
    std::thread::sleep(Duration::from_secs_f64(
        seconds + 2.0 * period.as_secs_f64(),
    ));
    let r = probe.finish();
    let steal = match (steal0, steal_seconds(cpu)) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    // log2 buckets: [0, 1 us), [1, 2), [2, 4), ... us.
    let mut hist = vec![0usize; 24];
    for &ns in &r.lateness_ns {
        let us = ns / 1000;
        let b = if us == 0 { 0 } else { 1 + us.ilog2() as usize };
        hist[b.min(23)] += 1;
    }
    while hist.len() > 1 && hist.last() == Some(&0) {
        hist.pop();
    }
    let histogram: Vec<serde_json::Value> = hist
        .iter()
        .enumerate()
        .map(|(b, n)| {
            let lo = if b == 0 { 0 } else { 1u64 << (b - 1) };
            serde_json::json!({"from_us": lo, "to_us": 1u64 << b, "count": n})
        })
        .collect();
    let late: Vec<serde_json::Value> = r
        .late(200_000)
        .into_iter()
        .map(|(t, ns, d)| {
            serde_json::json!({"tick_s": t, "late_us": ns as f64 / 1e3, "run_delay_us": d as f64 / 1e3})
        })
        .collect();
    // Where the late time went: waiting in the guest's run queue, or below the guest.
    let (mut late_ms, mut delay_ms) = (0.0, 0.0);
    for (l, d) in r.lateness_ns.iter().zip(&r.run_delay_ns) {
        if *l > 1_000_000 {
            late_ms += *l as f64 / 1e6;
            delay_ms += (*d).min(*l) as f64 / 1e6;
        }
    }
    let out = serde_json::json!({
        "seconds": seconds,
        "period_us": period_us,
        "cpu": r.cpu,
        "fifo": r.fifo,
        "start_s": r.start_s,
        "lateness": LatencyStats::from_ns(&r.lateness_ns),
        "histogram": histogram,
        "late_over_200us": late,
        "steal_seconds": steal,
        "wakes_over_1ms": {"lateness_ms": late_ms, "run_delay_ms": delay_ms},
        "run_delay_total_ms": r.run_delay_ns.iter().map(|d| *d as f64).sum::<f64>() / 1e6,
    });
    println!("{out}");
}
