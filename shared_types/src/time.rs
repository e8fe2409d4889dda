//! One clock for all processes: CLOCK_MONOTONIC is system-wide on Linux, so timestamps taken in
//! different processes can be subtracted to get IPC and end-to-end latencies.

/// Nanoseconds of CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// Nanoseconds of CPU time the calling thread has used (CLOCK_THREAD_CPUTIME_ID): what "on one
/// core" means when the machine is shared, for benchmarks that count work per CPU-second.
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec we own. Both clocks used here exist on
    // every Linux jumble runs on (CLOCK_THREAD_CPUTIME_ID since 2.6.12), so it cannot fail.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Milliseconds between two [`monotonic_ns`] readings (0 when `later` is earlier).
pub fn elapsed_ms(earlier_ns: u64, later_ns: u64) -> f64 {
    later_ns.saturating_sub(earlier_ns) as f64 / 1e6
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_increases() {
        let a = super::monotonic_ns();
        let b = super::monotonic_ns();
        assert!(b >= a && a > 0);
        assert_eq!(super::elapsed_ms(b, a), 0.0);
    }

    #[test]
    fn thread_cpu_time_grows_with_work() {
        let a = super::thread_cpu_ns();
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
        }
        assert!(super::thread_cpu_ns() > a, "{x}");
    }
}
