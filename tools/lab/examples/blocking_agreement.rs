//! The planner's blocked-way test against the simulated arm on simulated scenes:
//! `cargo run --release -p jumble-lab --example blocking_agreement -- [TASK] [SEED] [SCENES]`
//! (default: clearing, seed 2, 30 scenes; scene k has simulator seed `SEED * 1000003 + k`, as
//! `jumble run` and `jumble experiment` number them).

use jumble_lab::blocking_agreement;
use jumble_sim::SimConfig;
use jumble_types::Task;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = match args.first().map(String::as_str) {
        None | Some("clearing") => Task::Clearing,
        Some("search") => Task::Search,
        Some(other) => return Err(format!("unknown task {other:?} (clearing or search)").into()),
    };
    let seed: u64 = args.get(1).map_or(Ok(2), |s| s.parse())?;
    let scenes: u64 = args.get(2).map_or(Ok(30), |s| s.parse())?;
    let first = seed
        .checked_mul(1_000_003)
        .and_then(|s| s.checked_add(scenes).map(|_| s))
        .ok_or("seed * 1000003 + scenes overflows")?;
    let agreement = blocking_agreement(&SimConfig::default(), task, first..first + scenes)?;
    println!(
        "{} scenes of {task:?} from simulator seed {first}, ground-truth patches:\n",
        scenes
    );
    print!("{}", agreement.to_markdown());
    Ok(())
}
