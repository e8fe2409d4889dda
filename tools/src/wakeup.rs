//! Wake-up latency: how late a thread wakes from a sleep until an absolute time, on given CPUs
//! at a given priority. It is the floor under every deadline a process there keeps: work that
//! must end by a deadline can be late by this much whatever it does, so a process's reserve
//! (the time its anytime work stops before the budget ends) must cover it. rt-tests'
//! `cyclictest` measures the same; `jumble doctor --latency SECONDS` measures it for the
//! CPUs and priorities of a config's `[realtime]` sections, so that the reserves can be checked
//! against the machine they run on. A thread that sleeps most of the time does not see every
//! stall a busy realtime process does (the kernel's fair server runs the normal tasks that
//! process keeps waiting), so `jumble bench-deadlines --probe-cpu` runs a [`Probe`] beside the
//! real processes, under their load, and places each stall in the frames it hit.

use crate::realtime;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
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
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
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
        take_schedule(&schedule.cpus, schedule.priority)?;
        let end = monotonic_ns() + schedule.duration.as_nanos() as i128;
        let mut recorder = Recorder::new(u64::MAX, 0);
        wake_repeatedly(schedule.interval, |next| next <= end, &mut recorder);
        Ok(recorder.latency())
    })
    .join()
    .unwrap_or_else(|_| Err("the measuring thread panicked".into()))
}

/// What a process's own start-up does (`realtime::apply`), with its messages.
fn take_schedule(cpus: &[usize], priority: Option<u32>) -> Result<(), String> {
    if !cpus.is_empty() {
        realtime::pin(cpus, true)?;
    }
    if let Some(p) = priority {
        realtime::set_scheduler(libc::SCHED_FIFO, p as i32)
            .map_err(|e| realtime::fifo_refusal(p, &e))?;
    }
    Ok(())
}

/// A wake-up later than a [`Probe`]'s threshold: the thread could not run from `due_ns` (on
/// CLOCK_MONOTONIC, `jumble_types::time::monotonic_ns`) until `due_ns + late_ns`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Stall {
    pub due_ns: u64,
    pub late_ns: u64,
}

/// What a [`Probe`] recorded: its latencies, and every wake-up over its threshold in time order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ProbeRecord {
    pub latency: WakeupLatency,
    pub threshold_ms: f64,
    pub stalls: Vec<Stall>,
    /// Stalls over the threshold not kept (the record is bounded).
    pub stalls_not_kept: u64,
}

impl ProbeRecord {
    /// How long the probe could not run within `[from_ns, to_ns]` (the stalls' overlap with it,
    /// summed) and the longest single stall overlapping it, in ms.
    pub fn stalled_within(&self, from_ns: u64, to_ns: u64) -> (f64, f64) {
        // Stalls are in time order and do not overlap: the first that may reach `from_ns`
        // starts after the last that ended before it.
        let first = self
            .stalls
            .partition_point(|s| s.due_ns.saturating_add(s.late_ns) <= from_ns);
        let (mut total, mut longest) = (0u64, 0u64);
        for s in self.stalls[first..].iter().take_while(|s| s.due_ns < to_ns) {
            let overlap = s
                .due_ns
                .saturating_add(s.late_ns)
                .min(to_ns)
                .saturating_sub(s.due_ns.max(from_ns));
            total += overlap;
            longest = longest.max(s.late_ns);
        }
        (total as f64 / 1e6, longest as f64 / 1e6)
    }
}

/// A thread that wakes every interval on given CPUs at a given priority until it is finished,
/// recording every wake-up later than a threshold with its time: beside a run, it says when
/// the machine did not let a thread of that priority run, so that a missed deadline can be
/// told from a stall of the machine (a thread of the highest priority on its CPU is held back
/// only by the kernel, interrupts or the hypervisor).
pub struct Probe {
    stop: Arc<AtomicBool>,
    /// `None` once finished.
    thread: Option<std::thread::JoinHandle<ProbeRecord>>,
}

/// Stalls a probe keeps (16 bytes each, reserved at its start so that recording never
/// allocates).
const MAX_STALLS: usize = 1 << 20;

impl Probe {
    /// Start the probe; an error names the CPUs or the priority it could not get.
    pub fn start(
        cpus: &[usize],
        priority: Option<u32>,
        interval: Duration,
        threshold: Duration,
    ) -> Result<Probe, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (cpus, flag) = (cpus.to_vec(), stop.clone());
        let threshold_ns = threshold.as_nanos() as u64;
        let thread = std::thread::spawn(move || {
            let mut recorder = Recorder::new(threshold_ns, MAX_STALLS);
            let taken = take_schedule(&cpus, priority);
            let refused = taken.is_err();
            let _ = ready_tx.send(taken);
            if !refused {
                wake_repeatedly(interval, |_| !flag.load(Ordering::Relaxed), &mut recorder);
            }
            recorder.finish()
        });
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Probe {
                stop,
                thread: Some(thread),
            }),
            Ok(Err(why)) => {
                let _ = thread.join();
                Err(why)
            }
            Err(_) => Err("the probe thread ended before it started".into()),
        }
    }

    /// Stop the probe and return what it recorded.
    pub fn finish(mut self) -> Result<ProbeRecord, String> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .ok_or_else(|| "the probe was finished before".to_string())?
            .join()
            .map_err(|_| "the probe thread panicked".to_string())
    }
}

impl Drop for Probe {
    /// A probe dropped unfinished (an error on the way) stops too.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The histogram of wake-up latencies and the stalls over a threshold.
struct Recorder {
    histogram: Histogram<u64>,
    threshold_ns: u64,
    stalls: Vec<Stall>,
    capacity: usize,
    not_kept: u64,
}

impl Recorder {
    fn new(threshold_ns: u64, capacity: usize) -> Recorder {
        Recorder {
            histogram: Histogram::<u64>::new_with_bounds(1, MAX_RECORDED_US, 3)
                .expect("constant histogram bounds are valid"),
            threshold_ns,
            stalls: Vec::with_capacity(capacity),
            capacity,
            not_kept: 0,
        }
    }

    #[inline]
    fn record(&mut self, due_ns: i128, late_ns: u64) {
        self.histogram.saturating_record((late_ns / 1000).max(1));
        if late_ns > self.threshold_ns {
            if self.stalls.len() < self.capacity {
                self.stalls.push(Stall {
                    due_ns: due_ns.max(0) as u64,
                    late_ns,
                });
            } else {
                self.not_kept += 1;
            }
        }
    }

    fn latency(&self) -> WakeupLatency {
        let h = &self.histogram;
        let ms = |us: u64| us as f64 / 1000.0;
        let at = |q: f64| ms(h.value_at_quantile(q));
        let over = |threshold_us: u64| {
            h.iter_recorded()
                .filter(|v| v.value_iterated_to() > threshold_us)
                .map(|v| v.count_at_value())
                .sum()
        };
        WakeupLatency {
            wakeups: h.len(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            p999_ms: at(0.999),
            p9999_ms: at(0.9999),
            max_ms: ms(h.max()),
            over_1_ms: over(1000),
            over_2_ms: over(2000),
            over_5_ms: over(5000),
        }
    }

    fn finish(self) -> ProbeRecord {
        ProbeRecord {
            latency: self.latency(),
            threshold_ms: self.threshold_ns as f64 / 1e6,
            stalls: self.stalls,
            stalls_not_kept: self.not_kept,
        }
    }
}

/// Sleep to each next wake-up (absolute, one `interval` apart) while `go_on(next)`, recording
/// how late each came.
fn wake_repeatedly(interval: Duration, mut go_on: impl FnMut(i128) -> bool, r: &mut Recorder) {
    let interval = interval.as_nanos().max(1) as i128;
    let mut next = monotonic_ns() + interval;
    while go_on(next) {
        sleep_until_ns(next);
        let now = monotonic_ns();
        r.record(next, (now - next).max(0) as u64);
        next += interval;
        if next < now {
            // Fell behind by more than an interval: the missed wake-ups are not wake-ups.
            next = now + interval;
        }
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
    fn a_probe_records_every_wake_up_over_its_threshold_in_time_order_until_finished() {
        // Threshold 0: every wake-up is recorded (none comes at the very nanosecond).
        let probe = Probe::start(&[], None, Duration::from_millis(1), Duration::ZERO)
            .expect("the normal scheduler on any CPU is always granted");
        std::thread::sleep(Duration::from_millis(100));
        let record = probe.finish().expect("the probe ends when finished");
        let l = &record.latency;
        assert!((10..=120).contains(&l.wakeups), "{l:?}");
        assert_eq!(record.stalls.len() as u64, l.wakeups);
        assert_eq!(record.stalls_not_kept, 0);
        for pair in record.stalls.windows(2) {
            // The next wake-up is due after the last one came.
            assert!(
                pair[0].due_ns + pair[0].late_ns <= pair[1].due_ns,
                "{pair:?}"
            );
        }
        // The whole run's window holds every stall.
        let (first, last) = (record.stalls[0], *record.stalls.last().unwrap());
        let (total, longest) = record.stalled_within(first.due_ns, last.due_ns + last.late_ns);
        let sum: u64 = record.stalls.iter().map(|s| s.late_ns).sum();
        assert!(
            (total - sum as f64 / 1e6).abs() < 1e-9,
            "{total} vs {sum} ns"
        );
        // The histogram keeps microseconds to three significant digits.
        assert!(
            (longest - l.max_ms).abs() <= 0.002 + 0.01 * longest,
            "{longest} vs {}",
            l.max_ms
        );
    }

    #[test]
    fn a_probe_refused_its_cpu_says_so_at_start() {
        let err = Probe::start(
            &[realtime::MAX_CPU],
            None,
            Duration::from_millis(1),
            Duration::ZERO,
        )
        .err()
        .expect("no machine here has that CPU");
        assert!(err.contains("not on this machine"), "{err}");
    }

    #[test]
    fn the_stall_in_a_window_is_its_overlap_with_the_stalls() {
        let record = ProbeRecord {
            latency: WakeupLatency::default(),
            threshold_ms: 0.1,
            stalls: vec![
                Stall {
                    due_ns: 1_000_000,
                    late_ns: 2_000_000,
                },
                Stall {
                    due_ns: 10_000_000,
                    late_ns: 500_000,
                },
                Stall {
                    due_ns: 20_000_000,
                    late_ns: 5_000_000,
                },
            ],
            stalls_not_kept: 0,
        };
        // Half of the first stall, all of the second.
        assert_eq!(record.stalled_within(2_000_000, 15_000_000), (1.5, 2.0));
        // The third's first 3 ms; the first and second end before.
        assert_eq!(record.stalled_within(10_500_000, 23_000_000), (3.0, 5.0));
        // Between stalls: none.
        assert_eq!(record.stalled_within(3_000_000, 10_000_000), (0.0, 0.0));
        assert_eq!(record.stalled_within(30_000_000, 40_000_000), (0.0, 0.0));
    }

    #[test]
    fn a_reserve_covers_the_worst_wake_up_or_says_what_would() {
        assert_eq!(reserve_covers(2.0, 5.74), (false, 6.0));
        assert_eq!(reserve_covers(10.0, 5.74), (true, 6.0));
        assert_eq!(reserve_covers(2.0, 0.05), (true, 1.0));
    }
}
