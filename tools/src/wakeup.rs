//! Wake-up latency: how late a thread wakes from a sleep until an absolute time, on given CPUs
//! at a given priority. It is the floor under every deadline a process there keeps: work that
//! must end by a deadline can be late by this much whatever it does, so a process's reserve
//! (the time its anytime work stops before the budget ends) must cover it. rt-tests'
//! `cyclictest` measures the same; `jumble doctor --latency SECONDS` measures it for the
//! CPUs and priorities of a config's `[realtime]` sections, so that the reserves can be checked
//! against the machine they run on.

use crate::realtime;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::time::Duration;

/// One thread's schedule: where it runs and how often it wakes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Schedule {
    /// Empty: any CPU.
    pub cpus: Vec<usize>,
    /// `SCHED_FIFO` priority; `None`: the normal scheduler.
    pub priority: Option<u32>,
    pub interval: Duration,
    pub duration: Duration,
}

/// What a thread on a [`Schedule`] measured (times in ms).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WakeupLatency {
    pub wakeups: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub p9999_ms: f64,
    pub max_ms: f64,
    /// Wake-ups later than 1, 2 and 5 ms.
    pub over_1_ms: u64,
    pub over_2_ms: u64,
    pub over_5_ms: u64,
}

/// Latencies are recorded in microseconds, up to this many (one minute).
const MAX_RECORDED_US: u64 = 60_000_000;

fn monotonic_ns() -> i128 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    i128::from(t.tv_sec) * 1_000_000_000 + i128::from(t.tv_nsec)
}

/// Sleep until `ns` on the monotonic clock (absolute, so that no drift accumulates).
fn sleep_until_ns(ns: i128) {
    let t = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: the timespec is valid; a null remainder is allowed with TIMER_ABSTIME. An
    // interrupted sleep returns early and the wake-up is measured as it happened.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &t,
            std::ptr::null_mut(),
        );
    }
}

/// Run a thread on `schedule` and measure how late it wakes. An error names what the thread
/// could not get (its CPUs or its priority): a latency measured elsewhere than asked would
/// mislead.
pub fn measure(schedule: &Schedule) -> Result<WakeupLatency, String> {
    let schedule = schedule.clone();
    std::thread::spawn(move || {
        // What a process's own start-up does (`realtime::apply`), with its messages.
        if !schedule.cpus.is_empty() {
            realtime::pin(&schedule.cpus, true)?;
        }
        if let Some(p) = schedule.priority {
            realtime::set_scheduler(libc::SCHED_FIFO, p as i32)
                .map_err(|e| realtime::fifo_refusal(p, &e))?;
        }
        Ok(wake_repeatedly(&schedule))
    })
    .join()
    .unwrap_or_else(|_| Err("the measuring thread panicked".into()))
}

fn wake_repeatedly(schedule: &Schedule) -> WakeupLatency {
    let mut histogram = Histogram::<u64>::new_with_bounds(1, MAX_RECORDED_US, 3)
        .expect("constant histogram bounds are valid");
    let interval = schedule.interval.as_nanos().max(1) as i128;
    let start = monotonic_ns();
    let end = start + schedule.duration.as_nanos() as i128;
    let mut next = start + interval;
    while next <= end {
        sleep_until_ns(next);
        let now = monotonic_ns();
        let late_us = ((now - next).max(0) / 1000) as u64;
        histogram.saturating_record(late_us.max(1));
        next += interval;
        if next < now {
            // Fell behind by more than an interval: the missed wake-ups are not wake-ups.
            next = now + interval;
        }
    }
    let ms = |us: u64| us as f64 / 1000.0;
    let at = |q: f64| ms(histogram.value_at_quantile(q));
    let over = |threshold_us: u64| {
        histogram
            .iter_recorded()
            .filter(|v| v.value_iterated_to() > threshold_us)
            .map(|v| v.count_at_value())
            .sum()
    };
    WakeupLatency {
        wakeups: histogram.len(),
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        p999_ms: at(0.999),
        p9999_ms: at(0.9999),
        max_ms: ms(histogram.max()),
        over_1_ms: over(1000),
        over_2_ms: over(2000),
        over_5_ms: over(5000),
    }
}

/// Whether a reserve of `reserve_ms` covers the worst wake-up measured, and the whole number
/// of milliseconds that would.
pub fn reserve_covers(reserve_ms: f64, worst_ms: f64) -> (bool, f64) {
    (reserve_ms >= worst_ms, worst_ms.ceil().max(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_wakes_once_an_interval_and_its_quantiles_are_ordered() {
        let schedule = Schedule {
            cpus: Vec::new(),
            priority: None,
            interval: Duration::from_millis(1),
            duration: Duration::from_millis(200),
        };
        let l = measure(&schedule).expect("the normal scheduler on any CPU is always granted");
        // 200 wake-ups when none falls behind; every one that does costs the ones it skips.
        assert!((20..=200).contains(&l.wakeups), "{l:?}");
        assert!(l.p50_ms <= l.p99_ms && l.p99_ms <= l.p9999_ms && l.p9999_ms <= l.max_ms);
        assert!(l.over_5_ms <= l.over_2_ms && l.over_2_ms <= l.over_1_ms);
        assert!(l.over_1_ms <= l.wakeups);
    }

    #[test]
    fn a_cpu_the_machine_does_not_have_is_an_error_naming_it() {
        let schedule = Schedule {
            cpus: vec![realtime::MAX_CPU],
            priority: None,
            interval: Duration::from_millis(1),
            duration: Duration::from_millis(10),
        };
        let err = measure(&schedule).expect_err("no machine here has that CPU");
        assert!(
            err.contains(&format!("CPU {}: not on this machine", realtime::MAX_CPU)),
            "{err}"
        );
    }

    #[test]
    fn a_reserve_covers_the_worst_wake_up_or_says_what_would() {
        assert_eq!(reserve_covers(2.0, 5.74), (false, 6.0));
        assert_eq!(reserve_covers(10.0, 5.74), (true, 6.0));
        assert_eq!(reserve_covers(2.0, 0.05), (true, 1.0));
    }
}
