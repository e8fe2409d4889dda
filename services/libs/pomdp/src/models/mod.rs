//! Benchmark problems implemented as generative models.
pub mod rocksample;
pub mod tiger;

#[cfg(test)]
pub(crate) mod bandit;
