//! What `train-pairs` and `eval-perception` share: the simulated-scene flags (the two TOML
//! config files and the task list), progress lines, the report printer, and how the lab's
//! errors map onto the one exit-code convention of [`crate::error`]: a bad option or file is a
//! bad input (exit code 2) naming its flag or file, anything else a runtime failure (1).

use std::fmt::Display;
use std::path::{Path, PathBuf};

use anyhow::Context;
use jumble_composition::PairEvidence;
use jumble_lab::LabError;
use jumble_perception::PerceptionConfig;
use jumble_sim::SimConfig;
use jumble_types::Task;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::config::{JumbleConfig, TaskArg};
use crate::{BadInput, CliError, CliResult};

/// A failed run over scenes: a bad option is a bad input naming its flag, anything else a
/// runtime failure described by `doing`.
pub fn lab_failure(error: LabError, doing: &str) -> CliError {
    match error {
        LabError::Options { option, reason } => {
            let flag = match option {
                "tasks" => "task".to_string(),
                other => other.replace('_', "-"),
            };
            CliError::bad_input(anyhow::anyhow!("--{flag}: {reason}"))
        }
        e => CliError::from(anyhow::Error::new(e).context(doing.to_string())),
    }
}

/// The flags of the simulated scenes a command runs over.
#[derive(clap::Args, Debug)]
pub struct SceneArgs {
    /// Simulator config (TOML, the fields of the deployment config's `[sim]` section; missing
    /// fields take defaults), e.g. denser scenes: `[scene]` `clearing_objects = [16, 20]`.
    #[arg(long, conflicts_with = "deployment")]
    sim_config: Option<PathBuf>,
    /// Perception config (TOML, the fields of the deployment config's `[sampler.segmentation]`
    /// section; missing fields take defaults).
    #[arg(long, conflicts_with = "deployment")]
    config: Option<PathBuf>,
    /// A deployment config (what `jumble run --config` takes): its `[sim]` and
    /// `[sampler.segmentation]` sections, e.g. `configs/kinect-v1.toml`.
    #[arg(long)]
    deployment: Option<PathBuf>,
    /// Tasks of the scenes, comma-separated (training cycles through them).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [TaskArg::Clearing, TaskArg::Search])]
    task: Vec<TaskArg>,
}

/// The scene flags, read and checked.
pub struct SceneInputs {
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
    pub tasks: Vec<Task>,
    /// How the MCMC weighs the pair probabilities: the deployment's `[sampler.belief]`, the
    /// paper's chain without one.
    pub evidence: PairEvidence,
}

impl SceneArgs {
    /// Read the config files; a bad input naming the file and what is wrong with it.
    pub fn load(&self) -> Result<SceneInputs, CliError> {
        let (perception, sim, evidence) = match &self.deployment {
            Some(path) => {
                let config = JumbleConfig::load(Some(path))?;
                let evidence = config.sampler.belief.evidence();
                (config.sampler.segmentation, config.sim, evidence)
            }
            None => (
                read_config(self.config.as_deref(), PerceptionConfig::validate).bad_input()?,
                read_config(self.sim_config.as_deref(), SimConfig::validate).bad_input()?,
                PairEvidence::default(),
            ),
        };
        Ok(SceneInputs {
            perception,
            sim,
            tasks: self.task.iter().map(|&t| t.into()).collect(),
            evidence,
        })
    }
}

/// The TOML config at `path` (missing fields take defaults), checked by `validate`; the
/// defaults without a file.
fn read_config<T, E: Display>(
    path: Option<&Path>,
    validate: impl Fn(&T) -> Result<(), E>,
) -> anyhow::Result<T>
where
    T: DeserializeOwned + Default,
{
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let config: T = toml::from_str(&text).map_err(|e| in_file(path, e))?;
    validate(&config).map_err(|e| in_file(path, e))?;
    Ok(config)
}

fn in_file(path: &Path, error: impl Display) -> anyhow::Error {
    anyhow::anyhow!("{}: {error}", path.display())
}

/// The report as one JSON object on standard output with `json`, else as `text` prints it.
pub fn print_report<R: Serialize>(json: bool, report: &R, text: impl FnOnce(&R)) -> CliResult {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        text(report);
    }
    Ok(())
}

/// A progress sink for the per-scene lines: standard error unless `quiet`.
pub fn progress(quiet: bool) -> impl FnMut(&str) {
    move |line: &str| {
        if !quiet {
            eprintln!("{line}");
        }
    }
}

/// A score with four decimals, `-` when there is none.
pub fn score(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.4}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Exit;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        scenes: SceneArgs,
    }

    fn load(args: &[&str]) -> Result<SceneInputs, String> {
        Cli::try_parse_from(std::iter::once("test").chain(args.iter().copied()))
            .map_err(|e| e.to_string())?
            .scenes
            .load()
            .map_err(|e| {
                assert_eq!(e.exit, Exit::BadInput, "{:#}", e.error);
                format!("{:#}", e.error)
            })
    }

    #[test]
    fn tasks_default_to_both_and_name_the_one_task_vocabulary() {
        let both = load(&[]).expect("defaults");
        assert_eq!(both.tasks, vec![Task::Clearing, Task::Search]);
        assert_eq!(both.perception, PerceptionConfig::default());
        let one = load(&["--task", "search"]).expect("one task");
        assert_eq!(one.tasks, vec![Task::Search]);
        let listed = load(&["--task", "search,clearing"]).expect("a list");
        assert_eq!(listed.tasks, vec![Task::Search, Task::Clearing]);
        assert!(load(&["--task", "both"]).is_err());
    }

    #[test]
    fn config_files_are_toml_and_a_bad_one_is_named() {
        let dir = tempfile::tempdir().expect("temp dir");
        let good = dir.path().join("perception.toml");
        std::fs::write(&good, "min_patch_pixels = 50\n").expect("write");
        let sim = dir.path().join("sim.toml");
        std::fs::write(&sim, "[scene]\nclearing_objects = [16, 20]\n").expect("write");
        let inputs = load(&[
            "--config",
            good.to_str().expect("utf-8"),
            "--sim-config",
            sim.to_str().expect("utf-8"),
        ])
        .expect("TOML configs");
        assert_eq!(inputs.perception.min_patch_pixels, 50);
        assert_eq!(inputs.sim.scene.clearing_objects, [16, 20]);

        let json = dir.path().join("perception.json");
        std::fs::write(&json, r#"{"min_patch_pixels": 50}"#).expect("write");
        let unknown = dir.path().join("unknown.toml");
        std::fs::write(&unknown, "colour_distanse = 0.1\n").expect("write");
        let invalid = dir.path().join("invalid.toml");
        std::fs::write(&invalid, "normal_radius = 0\n").expect("write");
        let missing = dir.path().join("missing.toml");
        for bad in [&json, &unknown, &invalid, &missing] {
            let path = bad.to_str().expect("utf-8");
            let e = load(&["--config", path]).err().expect("a bad config");
            assert!(e.contains(path), "{e}");
        }
    }

    #[test]
    fn a_deployment_config_gives_its_sim_and_segmentation_as_the_kinect_model_was_trained() {
        let kinect = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/kinect-v1.toml");
        let inputs = load(&["--deployment", kinect]).expect("the shipped kinect config");
        assert_eq!(inputs.sim.catalogue.name(), "household-room");
        assert!(inputs.sim.noise.disparity_quantum > 0.0 && inputs.sim.noise.vignetting > 0.0);
        // The shipped model was trained on exactly this segmentation and catalogue.
        let model = jumble_perception::PairModelChoice::Kinect
            .load()
            .expect("kinect model");
        assert_eq!(
            model.training.segmentation_differences(&inputs.perception),
            Vec::<String>::new()
        );
        assert!(model.training.segmentation.is_some());
        assert_eq!(model.training.catalogue, inputs.sim.catalogue.name());
        let config = JumbleConfig::load(Some(Path::new(kinect))).expect("loads");
        assert_eq!(config.sampler.pair_model.name(), "kinect");

        let both = load(&["--deployment", kinect, "--config", kinect]);
        assert!(
            both.err()
                .expect("conflict")
                .contains("cannot be used with")
        );
        let missing = load(&["--deployment", "/nonexistent/deployment.toml"]);
        assert!(
            missing
                .err()
                .expect("missing")
                .contains("/nonexistent/deployment.toml")
        );
    }

    #[test]
    fn bad_options_exit_2_and_other_failures_are_errors() {
        let option = LabError::Options {
            option: "calibration_fraction",
            reason: "must be in (0, 1)".into(),
        };
        let bad = lab_failure(option, "training");
        assert_eq!(bad.exit, Exit::BadInput);
        assert_eq!(bad.exit.code(), 2);
        assert!(format!("{:#}", bad.error).contains("--calibration-fraction"));
        let sim = LabError::Sim {
            seed: 1,
            message: "no scene".into(),
        };
        assert_eq!(lab_failure(sim, "training").exit, Exit::Failure);
    }
}
