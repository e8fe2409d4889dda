//! How PPGI's graph changes over many improvement passes on RockSample(7,8)'s initial belief, for
//! several acceptance thresholds (and z = 1 with Šidák's correction for the 13 candidates, and
//! z = 1 judged on a fresh sample, the holdout):
//! nodes changed per pass, and the graph's Monte-Carlo value from the belief (the same
//! simulations for every graph, so values are comparable).
//!
//! `cargo run --release -p jumble-pomdp --example ppgi_churn -- [PASSES] [SEED]`
use std::time::{Duration, Instant};

use jumble_pomdp::models::rocksample::RockSample;
use jumble_pomdp::suite::{Problem, ppgi_config};
use jumble_pomdp::{AcceptanceCorrection, ParticleBelief, Ppgi, PpgiConfig, SimRng};
use rand::SeedableRng;

fn main() {
    let mut args = std::env::args().skip(1);
    let passes: usize = args
        .next()
        .map_or(400, |a| a.parse().expect("PASSES: a count"));
    let seed: u64 = args
        .next()
        .map_or(2, |a| a.parse().expect("SEED: an integer"));
    let model = RockSample::new(7, 8, 0).expect("RockSample(7,8)");
    let mut rng = SimRng::seed_from_u64(seed);
    let belief = ParticleBelief::from_initial(&model, 1000, &mut rng);
    let base = ppgi_config(Problem::RockSample { size: 7, rocks: 8 });
    let window = (passes / 8).max(1);
    println!(
        "acceptance z | correction | passes | nodes changed per pass (mean over the last {window}) | graph value"
    );
    let sidak = AcceptanceCorrection::Sidak;
    let none = AcceptanceCorrection::None;
    let holdout = AcceptanceCorrection::Holdout;
    for (z, correction) in [
        (0.0, none),
        (1.0, none),
        (3.0, none),
        (1.0, sidak),
        (1.0, holdout),
    ] {
        let mut ppgi = Ppgi::new(
            &model,
            PpgiConfig {
                acceptance_z: z,
                acceptance_correction: correction,
                seed,
                ..base.clone()
            },
        );
        let (mut changed, mut since) = (0usize, 0usize);
        for pass in 1..=passes {
            let far = Instant::now() + Duration::from_secs(60);
            changed += ppgi.improve(&belief, far).expect("a pass").nodes_changed;
            if pass % window == 0 || pass == 1 {
                let per_pass = changed as f64 / (pass - since) as f64;
                let value = ppgi.policy_value(&belief, 4000, 99);
                let name = correction.name();
                println!("{z:>12} | {name:>10} | {pass:>6} | {per_pass:>8.2} | {value:.3}");
                (changed, since) = (0, pass);
            }
        }
    }
}
