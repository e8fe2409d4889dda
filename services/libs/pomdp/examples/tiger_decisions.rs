//! Tallies a solver's Tiger decisions against the optimal policy along real trajectories:
//! for each net listen count (hear-left minus hear-right since the last opening) how often it
//! listened, opened the door away from the louder side, or opened toward it.
//!
//! It also estimates the policy's value gap V* - V from the optimal Q-values (the belief is a
//! function of the net count, so value iteration over counts is exact): by the performance
//! difference lemma the gap of a 100-step episode is E[sum_t gamma^t (V*(b_t) - Q*(b_t, a_t))],
//! which has far less variance than the returns themselves.
//!
//! `cargo run --release -p jumble-pomdp --example tiger_decisions -- pomcp|ppgi BUDGET_MS STEPS [SEED]`
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use jumble_pomdp::models::tiger::{Tiger, TigerAction, TigerObservation};
use jumble_pomdp::suite::{Problem, pomcp_config, ppgi_config};
use jumble_pomdp::{OnlineSolver, ParticleBelief, Pomcp, PomdpModel, Ppgi, SimRng};
use rand::SeedableRng;

const MAX_NET: i32 = 12;

/// Optimal Q-values over net counts in -MAX_NET..=MAX_NET: [listen, open left, open right].
fn optimal_q(model: &Tiger) -> Vec<[f64; 3]> {
    let (p, g) = (model.listen_accuracy, model.discount);
    let n = (2 * MAX_NET + 1) as usize;
    // P(tiger left | net): each hear-left multiplies the odds by p / (1 - p).
    let belief_left = |net: i32| {
        let odds = (p / (1.0 - p)).powi(net);
        odds / (1.0 + odds)
    };
    let mut v = vec![0.0f64; n];
    let mut q = vec![[0.0f64; 3]; n];
    for _ in 0..3000 {
        let reset = v[MAX_NET as usize];
        for (i, row) in q.iter_mut().enumerate() {
            let net = i as i32 - MAX_NET;
            let bl = belief_left(net);
            let hear_left = bl * p + (1.0 - bl) * (1.0 - p);
            let up = (net + 1).min(MAX_NET) + MAX_NET;
            let down = (net - 1).max(-MAX_NET) + MAX_NET;
            row[0] = model.listen_reward
                + g * (hear_left * v[up as usize] + (1.0 - hear_left) * v[down as usize]);
            row[1] = bl * model.tiger_reward + (1.0 - bl) * model.treasure_reward + g * reset;
            row[2] = (1.0 - bl) * model.tiger_reward + bl * model.treasure_reward + g * reset;
        }
        for (value, row) in v.iter_mut().zip(&q) {
            *value = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        }
    }
    q
}

fn tally<S: OnlineSolver<Tiger>>(
    model: &Tiger,
    solver: &mut S,
    budget: Duration,
    steps: usize,
    seed: u64,
) {
    let mut world = SimRng::seed_from_u64(seed);
    let mut brng = SimRng::seed_from_u64(seed ^ 0xabc);
    let mut state = model.sample_initial_state(&mut world);
    let mut belief = ParticleBelief::from_initial(model, 1000, &mut brng);
    let mut net = 0i32;
    let mut counts: BTreeMap<i32, [u32; 3]> = BTreeMap::new();
    let mut last = None;
    let q = optimal_q(model);
    let (mut gap, mut discount, mut episodes) = (0.0f64, 1.0f64, 1usize);
    for step in 0..steps {
        if step > 0 && step % 100 == 0 {
            discount = 1.0;
            episodes += 1;
        }
        let started = Instant::now();
        if let Some((a, o)) = last {
            if std::env::var_os("NO_REUSE").is_some() {
                solver.reset();
            } else {
                solver.advance(a, o);
            }
            belief.update(model, a, o, &mut brng, started + budget / 10);
        }
        let (action, _) = solver.plan(&belief, started + budget).expect("plans");
        // 0 listen, 1 open the quiet side (optimal when |net| >= 2), 2 open the loud side.
        let kind = match action {
            TigerAction::Listen => 0,
            TigerAction::OpenRight if net >= 0 => 1,
            TigerAction::OpenLeft if net <= 0 => 1,
            _ => 2,
        };
        counts.entry(net).or_default()[kind] += 1;
        let row = q[(net.clamp(-MAX_NET, MAX_NET) + MAX_NET) as usize];
        let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let index = match action {
            TigerAction::Listen => 0,
            TigerAction::OpenLeft => 1,
            TigerAction::OpenRight => 2,
        };
        gap += discount * (best - row[index]);
        discount *= model.discount;
        let t = model.step(&mut state, action, &mut world);
        net = match (action, t.observation) {
            (TigerAction::Listen, TigerObservation::HearLeft) => net + 1,
            (TigerAction::Listen, TigerObservation::HearRight) => net - 1,
            _ => 0,
        };
        last = Some((action, t.observation));
    }
    println!(
        "V* from the uniform belief {:.3}; value gap per 100-step episode {:.3} ({} episodes)",
        q[MAX_NET as usize]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max),
        gap / episodes as f64,
        episodes
    );
    println!("net  listen  open-quiet  open-loud");
    for (net, [l, q, d]) in counts {
        println!("{net:3}  {l:6}  {q:10}  {d:9}");
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let solver = args.get(1).map_or("pomcp", String::as_str);
    let budget = Duration::from_millis(args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100));
    let steps = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(300);
    let seed = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let model = Tiger::default();
    match solver {
        "ppgi" => {
            let mut config = ppgi_config(Problem::Tiger);
            if let Some(w) = std::env::var("PPGI_W").ok().and_then(|v| v.parse().ok()) {
                config.width = w;
            }
            if let Some(l) = std::env::var("PPGI_L").ok().and_then(|v| v.parse().ok()) {
                config.leaf_rollout_steps = l;
            }
            let mut s = Ppgi::new(&model, config);
            tally(&model, &mut s, budget, steps, seed);
        }
        _ => {
            let mut config = pomcp_config(Problem::Tiger);
            if let Some(c) = std::env::var("POMCP_C").ok().and_then(|v| v.parse().ok()) {
                config.exploration = Some(c);
            }
            if let Some(d) = std::env::var("POMCP_DEPTH")
                .ok()
                .and_then(|v| v.parse().ok())
            {
                config.max_depth = d;
            }
            let mut s = Pomcp::new(&model, config);
            tally(&model, &mut s, budget, steps, seed);
        }
    }
}
