//! The planner's blocked-way test against the simulated arm on simulated scenes:
//! `cargo run --release -p jumble-lab --example blocking_agreement -- [TASK] [SEED] [SCENES]
//! [CONFIG]` (default: clearing, seed 2, 30 scenes, the built-in configuration; scene k has
//! simulator seed `SEED * 1000003 + k`, as `jumble run` and `jumble experiment` number them).
//! CONFIG is a jumble TOML file; its `[sim]` and `[planner.grasp.blocking]` sections are used.

use jumble_grasp::BlockingConfig;
use jumble_lab::blocking_agreement;
use jumble_sim::SimConfig;
use jumble_types::Task;

/// The sections of a jumble configuration file this example reads.
#[derive(serde::Deserialize, Default)]
#[serde(default)]
struct Config {
    sim: SimConfig,
    planner: Planner,
}

#[derive(serde::Deserialize, Default)]
#[serde(default)]
struct Planner {
    grasp: Grasp,
}

#[derive(serde::Deserialize, Default)]
#[serde(default)]
struct Grasp {
    blocking: BlockingConfig,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = match args.first().map(String::as_str) {
        None | Some("clearing") => Task::Clearing,
        Some("search") => Task::Search,
        Some(other) => return Err(format!("unknown task {other:?} (clearing or search)").into()),
    };
    let seed: u64 = args.get(1).map_or(Ok(2), |s| s.parse())?;
    let scenes: u64 = args.get(2).map_or(Ok(30), |s| s.parse())?;
    let config: Config = match args.get(3) {
        Some(path) => {
            toml::from_str(&std::fs::read_to_string(path)?).map_err(|e| format!("{path}: {e}"))?
        }
        None => Config::default(),
    };
    config.sim.validate()?;
    let first = seed
        .checked_mul(1_000_003)
        .and_then(|s| s.checked_add(scenes).map(|_| s))
        .ok_or("seed * 1000003 + scenes overflows")?;
    let agreement = blocking_agreement(
        &config.sim,
        &config.planner.grasp.blocking,
        task,
        first..first + scenes,
    )?;
    println!("{scenes} scenes of {task:?} from simulator seed {first}, ground-truth patches:\n");
    print!("{}", agreement.to_markdown());
    Ok(())
}
