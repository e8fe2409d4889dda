//! Maximum-likelihood fit of `P(y = 1 | x) = q * logistic(w . x)`, with a known factor
//! `q` in (0, 1] per example (the grasp quality of the success model; `q = 1` is plain
//! logistic regression), by Fisher scoring with a small ridge penalty. For `q = 1` Fisher
//! scoring is Newton's method (IRLS); with `q < 1` it is the Gauss-Newton step of the same
//! likelihood. Four or five weights and a few thousand examples: a dense solve is all it needs.

use serde::Serialize;

/// The fitted weights and how the iteration ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LogisticFit {
    pub weights: Vec<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Mean log-likelihood per example at the weights.
    pub mean_log_likelihood: f64,
}

/// One example: features (the first is usually the constant 1), the known factor, the outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct Example {
    pub x: Vec<f64>,
    pub q: f64,
    pub y: bool,
}

const MAX_ITERATIONS: usize = 100;
const TOLERANCE: f64 = 1e-9;
/// Probabilities are kept in [EPS, 1 - EPS] inside logarithms and weights.
const EPS: f64 = 1e-9;

fn sigmoid(z: f64) -> f64 {
    jumble_grasp::logistic(z)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Penalised mean log-likelihood of `w`.
fn objective(examples: &[Example], w: &[f64], l2: f64) -> f64 {
    let ll: f64 = examples
        .iter()
        .map(|e| {
            let p = (e.q * sigmoid(dot(&e.x, w))).clamp(EPS, 1.0 - EPS);
            if e.y { p.ln() } else { (1.0 - p).ln() }
        })
        .sum();
    let penalty: f64 = w.iter().skip(1).map(|v| v * v).sum();
    ll / examples.len() as f64 - 0.5 * l2 * penalty
}

/// Fit the weights; `l2` (per example, not on the first weight) keeps separable data finite.
/// `None` when there are no examples, the feature vectors differ in length or are not finite,
/// or a `q` is outside (0, 1].
pub fn fit(examples: &[Example], l2: f64) -> Option<LogisticFit> {
    let d = examples.first()?.x.len();
    let valid = examples
        .iter()
        .all(|e| e.x.len() == d && e.x.iter().all(|v| v.is_finite()) && e.q > 0.0 && e.q <= 1.0);
    if d == 0 || !valid || !(l2.is_finite() && l2 >= 0.0) {
        return None;
    }
    let n = examples.len() as f64;
    let mut w = vec![0.0; d];
    let mut current = objective(examples, &w, l2);
    for iteration in 1..=MAX_ITERATIONS {
        let mut gradient = vec![0.0; d];
        let mut fisher = vec![vec![0.0; d]; d];
        for e in examples {
            let s = sigmoid(dot(&e.x, &w));
            let p = (e.q * s).clamp(EPS, 1.0 - EPS);
            let dp = e.q * s * (1.0 - s);
            let y = if e.y { 1.0 } else { 0.0 };
            let g = (y - p) / (p * (1.0 - p)) * dp;
            let h = dp * dp / (p * (1.0 - p));
            for ((gi, row), &xi) in gradient.iter_mut().zip(&mut fisher).zip(&e.x) {
                *gi += g * xi / n;
                for (f, &xj) in row.iter_mut().zip(&e.x) {
                    *f += h * xi * xj / n;
                }
            }
        }
        for i in 1..d {
            gradient[i] -= l2 * w[i];
            fisher[i][i] += l2;
        }
        fisher[0][0] += 1e-12;
        let step = solve(fisher, gradient)?;
        // Halve the step until the objective does not decrease (Fisher scoring can overshoot
        // when q < 1).
        let mut scale = 1.0;
        let (next, value) = loop {
            let next: Vec<f64> = w.iter().zip(&step).map(|(a, b)| a + scale * b).collect();
            let value = objective(examples, &next, l2);
            if value >= current - 1e-12 || scale < 1e-6 {
                break (next, value);
            }
            scale *= 0.5;
        };
        let change = next
            .iter()
            .zip(&w)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        w = next;
        current = value;
        if change < TOLERANCE {
            return Some(LogisticFit {
                mean_log_likelihood: objective(examples, &w, 0.0),
                weights: w,
                iterations: iteration,
                converged: true,
            });
        }
    }
    Some(LogisticFit {
        mean_log_likelihood: objective(examples, &w, 0.0),
        weights: w,
        iterations: MAX_ITERATIONS,
        converged: false,
    })
}

/// Solve `a x = b` by Gaussian elimination with partial pivoting; `None` if singular.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let d = b.len();
    for col in 0..d {
        let pivot = (col..d).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (upper, lower) = a.split_at_mut(col + 1);
        let pivot_row = &upper[col];
        for (offset, row) in lower.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (v, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *v -= f * p;
            }
            b[col + 1 + offset] -= f * b[col];
        }
    }
    let mut x = vec![0.0; d];
    for row in (0..d).rev() {
        let tail: f64 = (row + 1..d).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn synthetic(truth: &[f64], n: usize, with_quality: bool) -> Vec<Example> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        (0..n)
            .map(|_| {
                let x = vec![1.0, rng.random::<f64>(), rng.random::<f64>() * 4.0 - 2.0];
                let q = if with_quality {
                    rng.random_range(0.3..=1.0)
                } else {
                    1.0
                };
                let y = rng.random::<f64>() < q * sigmoid(dot(&x, truth));
                Example { x, q, y }
            })
            .collect()
    }

    #[test]
    fn the_fit_recovers_known_weights() {
        let truth = [1.5, -2.5, 0.8];
        let fit = fit(&synthetic(&truth, 20_000, false), 0.0).expect("fit");
        assert!(fit.converged);
        for (w, t) in fit.weights.iter().zip(truth) {
            assert!((w - t).abs() < 0.15, "{:?} vs {truth:?}", fit.weights);
        }
    }

    #[test]
    fn a_known_quality_factor_is_not_absorbed_into_the_weights() {
        let truth = [2.0, -1.5, 0.5];
        let examples = synthetic(&truth, 20_000, true);
        let fit = fit(&examples, 0.0).expect("fit");
        for (w, t) in fit.weights.iter().zip(truth) {
            assert!((w - t).abs() < 0.25, "{:?} vs {truth:?}", fit.weights);
        }
    }

    #[test]
    fn separable_data_stays_finite_with_a_penalty() {
        let examples: Vec<Example> = (0..100)
            .map(|i| Example {
                x: vec![1.0, i as f64 / 100.0],
                q: 1.0,
                y: i >= 50,
            })
            .collect();
        let fit = fit(&examples, 1e-3).expect("fit");
        assert!(fit.weights.iter().all(|w| w.is_finite()));
        assert!(fit.weights[1] > 10.0, "{:?}", fit.weights);
    }

    #[test]
    fn bad_examples_are_refused() {
        assert!(fit(&[], 0.0).is_none());
        let bad_q = Example {
            x: vec![1.0],
            q: 0.0,
            y: true,
        };
        assert!(fit(&[bad_q], 0.0).is_none());
        let ragged = [
            Example {
                x: vec![1.0],
                q: 1.0,
                y: true,
            },
            Example {
                x: vec![1.0, 2.0],
                q: 1.0,
                y: false,
            },
        ];
        assert!(fit(&ragged, 0.0).is_none());
    }
}
