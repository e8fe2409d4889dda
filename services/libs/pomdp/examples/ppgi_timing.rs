//! Timing probe for PPGI passes: prints how long one improvement pass takes per problem.
use std::time::{Duration, Instant};

use jumble_pomdp::models::tiger::Tiger;
use jumble_pomdp::suite::{Problem, ppgi_config};
use jumble_pomdp::{OnlineSolver, ParticleBelief, Ppgi, SimRng};
use rand::SeedableRng;

fn main() {
    let model = Tiger::default();
    let mut rng = SimRng::seed_from_u64(1);
    let belief = ParticleBelief::from_initial(&model, 1000, &mut rng);
    let mut ppgi = Ppgi::new(&model, ppgi_config(Problem::Tiger));
    for _ in 0..10 {
        let t = Instant::now();
        let o = ppgi
            .improve(&belief, Instant::now() + Duration::from_secs(1))
            .expect("ok");
        eprintln!("pass {:?} {:?}", t.elapsed(), o);
    }
    for budget in [5u64, 20] {
        for _ in 0..5 {
            let t = Instant::now();
            let (_, s) = ppgi
                .plan(&belief, t + Duration::from_millis(budget))
                .expect("ok");
            eprintln!(
                "plan {budget} ms: {:?} passes {}",
                t.elapsed(),
                s.iterations
            );
        }
    }
}
