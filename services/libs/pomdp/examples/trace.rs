//! Prints one POMCP episode on RockSample(7,8): action, observation, reward, root values.
use std::time::{Duration, Instant};

use jumble_pomdp::models::rocksample::RockSample;
use jumble_pomdp::{OnlineSolver, ParticleBelief, Pomcp, PomcpConfig, PomdpModel, SimRng};
use rand::SeedableRng;

fn main() {
    let model = RockSample::new(7, 8, 0).expect("valid");
    let mut world = SimRng::seed_from_u64(3);
    let mut brng = SimRng::seed_from_u64(4);
    let mut state = model.sample_initial_state(&mut world);
    println!("good rocks {:08b}", state.good);
    let mut belief = ParticleBelief::from_initial(&model, 1000, &mut brng);
    let mut pomcp = Pomcp::new(&model, PomcpConfig::default());
    for step in 0..60 {
        let (a, stats) = pomcp
            .plan(&belief, Instant::now() + Duration::from_millis(200))
            .expect("plan");
        let mut vals = pomcp.root_action_values();
        vals.sort_by(|x, y| y.2.total_cmp(&x.2));
        let t = model.step(&mut state, a, &mut world);
        println!(
            "{step:2} pos ({},{}) {:?} -> {:?} r {} sims {} top {:?}",
            state.x,
            state.y,
            a,
            t.observation,
            t.reward,
            stats.iterations,
            &vals[..3.min(vals.len())]
        );
        if t.terminal {
            break;
        }
        pomcp.advance(a, t.observation);
        belief.update(
            &model,
            a,
            t.observation,
            &mut brng,
            Instant::now() + Duration::from_millis(10),
        );
    }
}
