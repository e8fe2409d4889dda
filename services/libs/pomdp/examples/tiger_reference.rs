//! The optimal Tiger policy in closed form (listen until one side was heard twice more than the
//! other, then open the other door) run through the same evaluator, worlds and seeds as
//! `jumble pomdp --problem tiger`: the reference a solver's score on those worlds compares with.
//!
//! `cargo run --release -p jumble-pomdp --example tiger_reference -- EPISODES SEED`
use std::time::Duration;

use jumble_pomdp::EvalConfig;
use jumble_pomdp::models::tiger::{OptimalPolicy, Tiger};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let episodes = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let seed = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let model = Tiger::default();
    let config = EvalConfig {
        episodes,
        budget: Duration::from_millis(100),
        max_steps: 100,
        particles: 1000,
        belief_share: 0.1,
        seed,
        threads: 1,
        worlds: None,
    };
    let report = OptimalPolicy::evaluate(&model, &config).expect("runs");
    let conditional = report.conditional.unwrap_or_default();
    println!(
        "optimal policy, {episodes} episodes, seed {seed}: sampled {:.3} +- {:.3}, conditional {:.3} +- {:.3}",
        report.mean_return, report.stderr, conditional.mean, conditional.stderr
    );
}
