//! Effective sample size of binary connection traces (Gelman et al., Bayesian Data Analysis,
//! 3rd ed., Sec. 11.5, single chain).
//!
//! For a 0/1 trace the variogram `V_t = mean over i of (x_{i+t} - x_i)^2` is the fraction of
//! positions where `x_i XOR x_{i+t}` is set, so each lag is a shifted XOR and a popcount over
//! the bit-packed trace: 64 time steps per instruction, no FFT. Then
//! `rho_t = 1 - V_t / (2 var)`, `tau = 1 + 2 sum_{t=1}^{T} rho_t` with T the first odd lag for
//! which `rho_{T+1} + rho_{T+2} < 0`, and `ESS = len / tau`.

/// Per-connection 0/1 traces, bit-packed along time.
#[derive(Debug, Clone)]
pub(crate) struct ConnectionTraces {
    len: usize,
    /// `traces[edge]` holds `len` bits.
    traces: Vec<Vec<u64>>,
}

/// The minimum ESS over connections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MinEss {
    /// Minimum over the connections that changed at least once in the trace; `None` when all
    /// of them are constant.
    pub(crate) min_over_varying: Option<f64>,
    /// How many connections never changed.
    pub(crate) constant: usize,
}

impl ConnectionTraces {
    pub(crate) fn new(edges: usize) -> Self {
        Self {
            len: 0,
            traces: vec![Vec::new(); edges],
        }
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Appends one time step: connection `e` is on iff bit `e` of `on` is set.
    pub(crate) fn push(&mut self, on: &[u64]) {
        let (word, bit) = (self.len >> 6, self.len & 63);
        if bit == 0 {
            for trace in &mut self.traces {
                trace.push(0);
            }
        }
        for (k, &w) in on.iter().enumerate() {
            let mut rest = w;
            while rest != 0 {
                let edge = k * 64 + rest.trailing_zeros() as usize;
                rest &= rest - 1;
                if let Some(trace) = self.traces.get_mut(edge) {
                    trace[word] |= 1 << bit;
                }
            }
        }
        self.len += 1;
    }

    #[cfg(test)]
    pub(crate) fn min_ess(&self) -> MinEss {
        self.min_ess_before(None)
            .expect("without a deadline the evaluation runs to the end")
    }

    /// [`Self::min_ess`], given up (`None`) when `deadline` passes: the cost of a trace's ESS
    /// grows with its autocorrelation time as well as its length, so no reserve kept from the
    /// previous evaluation bounds it. The clock is read every [`LAG_CHECK`] lags of a trace,
    /// from its first.
    pub(crate) fn min_ess_before(&self, deadline: Option<std::time::Instant>) -> Option<MinEss> {
        let mut min: Option<f64> = None;
        let mut constant = 0;
        for trace in &self.traces {
            match binary_ess_before(trace, self.len, deadline).ok()? {
                Some(ess) => min = Some(min.map_or(ess, |m: f64| m.min(ess))),
                None => constant += 1,
            }
        }
        Some(MinEss {
            min_over_varying: min,
            constant,
        })
    }
}

/// Number of `i < len - lag` with bit `i` != bit `i + lag`.
fn xor_count(bits: &[u64], len: usize, lag: usize) -> u64 {
    let m = len - lag;
    let (q, r) = (lag >> 6, (lag & 63) as u32);
    let word = |k: usize| bits.get(k).copied().unwrap_or(0);
    let shifted = |k: usize| {
        if r == 0 {
            word(k + q)
        } else {
            (word(k + q) >> r) | (word(k + q + 1) << (64 - r))
        }
    };
    let full = m >> 6;
    let mut count = 0u64;
    for (k, &w) in bits.iter().enumerate().take(full) {
        count += u64::from((w ^ shifted(k)).count_ones());
    }
    let rem = m & 63;
    if rem != 0 {
        let mask = (1u64 << rem) - 1;
        count += u64::from(((word(full) ^ shifted(full)) & mask).count_ones());
    }
    count
}

/// Lags of one trace between reads of the clock (a lag is one XOR and popcount per 64 states:
/// at most a few microseconds on the longest chains).
const LAG_CHECK: usize = 16;

/// The deadline passed during an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Expired;

/// Gelman et al.'s ESS of the 0/1 trace `bits[..len]`; `None` for a constant trace (zero
/// variance: the autocorrelation is undefined). Capped at `len`: for a stopping rule that is
/// meant as a lower bound, an antithetic trace is not credited with more samples than it has.
#[cfg(test)]
pub(crate) fn binary_ess(bits: &[u64], len: usize) -> Option<f64> {
    binary_ess_before(bits, len, None).expect("no deadline")
}

/// [`binary_ess`], given up when `deadline` passes.
fn binary_ess_before(
    bits: &[u64],
    len: usize,
    deadline: Option<std::time::Instant>,
) -> Result<Option<f64>, Expired> {
    if len < 2 {
        return Ok(None);
    }
    let ones: u64 = bits.iter().map(|w| u64::from(w.count_ones())).sum();
    if ones == 0 || ones as usize == len {
        return Ok(None);
    }
    let mean = ones as f64 / len as f64;
    let two_var = 2.0 * mean * (1.0 - mean);
    let rho = |lag: usize| 1.0 - xor_count(bits, len, lag) as f64 / (len - lag) as f64 / two_var;
    let tau = 1.0 + 2.0 * truncated_autocorrelation_sum(len, rho, deadline)?;
    let ess = if tau > 0.0 {
        len as f64 / tau
    } else {
        len as f64
    };
    Ok(Some(ess.min(len as f64)))
}

/// Gelman et al.'s truncated sum of the autocorrelations `rho(1..)` of a trace of `len`
/// states: rho(1), then the pairs rho(t + 1) + rho(t + 2) for odd t up to the first negative
/// pair; given up when `deadline` passes (read every [`LAG_CHECK`] lags).
fn truncated_autocorrelation_sum(
    len: usize,
    rho: impl Fn(usize) -> f64,
    deadline: Option<std::time::Instant>,
) -> Result<f64, Expired> {
    let mut sum = rho(1);
    let mut t = 1;
    while t + 2 < len {
        // Two lags a pair: t - 1 lags done.
        if let Some(d) = deadline
            && (t - 1).is_multiple_of(LAG_CHECK)
            && std::time::Instant::now() >= d
        {
            return Err(Expired);
        }
        let pair = rho(t + 1) + rho(t + 2);
        if pair < 0.0 {
            break;
        }
        sum += pair;
        t += 2;
    }
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn pack(xs: &[bool]) -> Vec<u64> {
        let mut out = vec![0u64; xs.len().div_ceil(64)];
        for (i, &x) in xs.iter().enumerate() {
            if x {
                out[i / 64] |= 1 << (i % 64);
            }
        }
        out
    }

    /// Direct O(n * lags) reference of the same estimator on f64s: the autocorrelations come
    /// from the trace itself instead of XOR counts (the truncation rule is the same function).
    fn reference_ess(xs: &[bool]) -> Option<f64> {
        let n = xs.len();
        let x: Vec<f64> = xs.iter().map(|&b| f64::from(u8::from(b))).collect();
        let mean = x.iter().sum::<f64>() / n as f64;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        if var == 0.0 {
            return None;
        }
        let rho = |t: usize| {
            let v: f64 =
                (0..n - t).map(|i| (x[i + t] - x[i]).powi(2)).sum::<f64>() / (n - t) as f64;
            1.0 - v / (2.0 * var)
        };
        let sum = truncated_autocorrelation_sum(n, rho, None).expect("no deadline");
        Some((n as f64 / (1.0 + 2.0 * sum)).min(n as f64))
    }

    #[test]
    fn xor_count_matches_direct_count_at_every_lag() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        for len in [2usize, 63, 64, 65, 200, 517] {
            let xs: Vec<bool> = (0..len).map(|_| rng.random_bool(0.3)).collect();
            let bits = pack(&xs);
            for lag in 1..len {
                let direct = (0..len - lag).filter(|&i| xs[i] != xs[i + lag]).count() as u64;
                assert_eq!(xor_count(&bits, len, lag), direct, "len {len} lag {lag}");
            }
        }
    }

    #[test]
    fn matches_the_reference_estimator() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        // A sticky two-state chain: flips with probability 0.05 per step.
        let mut state = false;
        let xs: Vec<bool> = (0..3000)
            .map(|_| {
                if rng.random_bool(0.05) {
                    state = !state;
                }
                state
            })
            .collect();
        let fast = binary_ess(&pack(&xs), xs.len()).expect("varying");
        let slow = reference_ess(&xs).expect("varying");
        assert!((fast - slow).abs() < 1e-9 * slow, "{fast} vs {slow}");
    }

    #[test]
    fn independent_bits_have_ess_near_their_count_and_sticky_bits_far_less() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let n = 20_000;
        let iid: Vec<bool> = (0..n).map(|_| rng.random_bool(0.4)).collect();
        let ess = binary_ess(&pack(&iid), n).expect("varying");
        assert!(ess > 0.85 * n as f64, "iid ess {ess}");
        // Flip probability f: rho_t = (1 - 2f)^t, tau = (1 - f) / f = 19 for f = 0.05.
        let mut state = false;
        let sticky: Vec<bool> = (0..n)
            .map(|_| {
                if rng.random_bool(0.05) {
                    state = !state;
                }
                state
            })
            .collect();
        let ess = binary_ess(&pack(&sticky), n).expect("varying");
        let expected = n as f64 / 19.0;
        assert!(
            (ess - expected).abs() < 0.35 * expected,
            "sticky ess {ess}, expected about {expected}"
        );
    }

    #[test]
    fn constant_traces_have_no_ess_and_traces_push_bits() {
        assert_eq!(binary_ess(&pack(&[true; 100]), 100), None);
        assert_eq!(binary_ess(&pack(&[false; 100]), 100), None);
        let mut traces = ConnectionTraces::new(3);
        for t in 0..130 {
            let word = if t % 2 == 0 { 0b011 } else { 0b001 };
            traces.push(&[word]);
        }
        assert_eq!(traces.len(), 130);
        let min = traces.min_ess();
        // Edge 0 always on, edge 2 always off: both constant; edge 1 alternates.
        assert_eq!(min.constant, 2);
        assert!(min.min_over_varying.is_some());
    }

    #[test]
    fn a_long_sticky_trace_gives_up_inside_its_lags_at_the_deadline() {
        // Flips with probability 0.001: positive autocorrelations for thousands of lags.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let mut x = false;
        let sticky: Vec<bool> = (0..100_000)
            .map(|_| {
                if rng.random::<f64>() < 0.001 {
                    x = !x;
                }
                x
            })
            .collect();
        let bits = pack(&sticky);
        let past = std::time::Instant::now();
        assert_eq!(
            binary_ess_before(&bits, sticky.len(), Some(past)),
            Err(Expired)
        );
        assert_eq!(
            binary_ess_before(&bits, sticky.len(), None),
            Ok(binary_ess(&bits, sticky.len()))
        );
    }

    #[test]
    fn an_evaluation_past_its_deadline_gives_up_and_one_before_it_is_the_full_one() {
        let mut traces = ConnectionTraces::new(2);
        for t in 0..500u64 {
            traces.push(&[((t % 3) & 1) | (((t % 5) & 1) << 1)]);
        }
        let full = traces.min_ess();
        assert!(full.min_over_varying.is_some());
        let now = std::time::Instant::now();
        assert_eq!(traces.min_ess_before(Some(now)), None);
        let later = now + std::time::Duration::from_secs(60);
        assert_eq!(traces.min_ess_before(Some(later)), Some(full));
        assert_eq!(traces.min_ess_before(None), Some(full));
    }
}
