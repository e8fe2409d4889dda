//! `jumble sensor|sampler|planner|control|hardware`: each process on its own, so that on a robot
//! PC a camera or arm driver can replace ours behind the same services.

use crate::config::JumbleConfig;
use crate::error::{BadInput, CliError, CliResult};
use crate::telemetry;
use jumble_types::services::Deployment;
use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone)]
pub struct Common {
    /// Configuration file (TOML); the defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Deployment name: the services' root and the shared-memory prefix (overrides the config).
    #[arg(long)]
    pub deployment: Option<String>,
    /// Write a Chrome/Perfetto trace of this process's spans into this directory.
    #[arg(long)]
    pub trace_dir: Option<PathBuf>,
}

impl Common {
    /// Starts the process's logging and tracing, reads its config, applies its `[realtime]`
    /// options (a refusal is a warning, or the end when the section says `required`), and runs
    /// `service` on it with the deployment (the flag's, else the config's).
    fn serve(
        &self,
        process: &str,
        service: impl FnOnce(JumbleConfig, Deployment) -> anyhow::Result<()>,
    ) -> CliResult {
        let _t = telemetry::init(process, self.trace_dir.as_deref())?;
        let config = JumbleConfig::load(self.config.as_deref())?;
        let deployment = match &self.deployment {
            Some(name) => Deployment::new(name.clone())
                .map_err(|e| anyhow::anyhow!("--deployment {name:?}: {e}"))
                .bad_input()?,
            None => config.deployment.clone(),
        };
        crate::realtime::apply(&config.realtime.request(process))?;
        service(config, deployment).map_err(CliError::from)
    }
}

#[derive(clap::Args, Debug)]
pub struct SensorArgs {
    #[command(flatten)]
    pub common: Common,
    /// Replay the PCD files of this directory (name order) instead of the simulated camera.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Record every published frame as PCD into this directory.
    #[arg(long)]
    pub record: Option<PathBuf>,
}

pub fn sensor(args: SensorArgs) -> CliResult {
    let replay = args.replay.is_some();
    let result = args.common.serve("sensor", |config, deployment| {
        let source = match &args.replay {
            Some(dir) => jumble_sensor::Source::Replay {
                dir: dir.clone(),
                defaults: jumble_sensor::pcd::ReplayDefaults::default(),
            },
            None => jumble_sensor::Source::Sim {
                sim: Box::new(config.sim.clone()),
                catalogue: config.sim.catalogue.load()?,
            },
        };
        if let Some(dir) = &args.record {
            std::fs::create_dir_all(dir)?;
        }
        jumble_sensor::run(jumble_sensor::SensorArgs {
            deployment,
            config: config.sensor,
            source,
            record: args.record,
        })
    });
    // A replayed file that is not a usable PCD is the user's input, not a runtime failure.
    result.map_err(|err| {
        let bad_file = err
            .error
            .chain()
            .any(|cause| cause.is::<jumble_sensor::pcd::PcdError>());
        if replay && bad_file {
            CliError::bad_input(err.error)
        } else {
            err
        }
    })
}

#[derive(clap::Args, Debug)]
pub struct ServiceArgs {
    #[command(flatten)]
    pub common: Common,
}

pub fn sampler(args: ServiceArgs) -> CliResult {
    args.common.serve("sampler", |config, deployment| {
        jumble_sampler::run(jumble_sampler::SamplerArgs {
            deployment,
            config: config.sampler,
            grasp: config.planner.grasp,
        })
    })
}

pub fn planner(args: ServiceArgs) -> CliResult {
    args.common.serve("planner", |config, deployment| {
        jumble_planner::run(jumble_planner::PlannerArgs {
            deployment,
            config: config.planner,
        })
    })
}

#[derive(clap::Args, Debug)]
pub struct StatefulArgs {
    #[command(flatten)]
    pub common: Common,
    /// Directory for the process's persisted state (grasp history, world state).
    #[arg(long, default_value = "runs/service")]
    pub run_dir: PathBuf,
}

pub fn control(args: StatefulArgs) -> CliResult {
    args.common.serve("control", |config, deployment| {
        jumble_control::run(jumble_control::ControlArgs {
            deployment,
            config: config.control,
            run_dir: args.run_dir,
        })
    })
}

pub fn hardware(args: StatefulArgs) -> CliResult {
    args.common.serve("hardware", |config, deployment| {
        let catalogue = config.sim.catalogue.load()?;
        jumble_hardware::run(jumble_hardware::HardwareArgs {
            deployment,
            sim: config.sim,
            catalogue,
            grasp: config.planner.grasp,
            run_dir: args.run_dir,
        })
    })
}
