//! What `train-pairs` and `eval-perception` share: the simulated-scene flags (the two TOML
//! config files and the task list), progress lines, and the command-line convention: a bad
//! input (a file, a flag, a config) exits with code 2 and a message naming it; a failure while
//! running is an error (exit code 1).

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use jumble_lab::LabError;
use jumble_perception::PerceptionConfig;
use jumble_sim::SimConfig;
use jumble_types::Task;
use serde::de::DeserializeOwned;

use crate::config::TaskArg;

const EXIT_BAD_INPUT: u8 = 2;

/// Report a bad input of `command` and give its exit code.
pub fn bad_input(command: &str, message: impl Display) -> ExitCode {
    eprintln!("jumble {command}: {message}");
    ExitCode::from(EXIT_BAD_INPUT)
}

/// A failed run over scenes: a bad option is a bad input naming its flag, anything else a
/// runtime error described by `doing`.
pub fn lab_failure(command: &str, error: LabError, doing: &str) -> anyhow::Result<ExitCode> {
    match error {
        LabError::Options { option, reason } => {
            let flag = match option {
                "tasks" => "task".to_string(),
                other => other.replace('_', "-"),
            };
            Ok(bad_input(command, format!("--{flag}: {reason}")))
        }
        e => Err(e).context(doing.to_string()),
    }
}

/// The flags of the simulated scenes a command runs over.
#[derive(clap::Args, Debug)]
pub struct SceneArgs {
    /// Simulator config (TOML, the fields of the deployment config's `[sim]` section; missing
    /// fields take defaults), e.g. denser scenes: `[scene]` `clearing_objects = [16, 20]`.
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Perception config (TOML, the fields of the deployment config's `[sampler.segmentation]`
    /// section; missing fields take defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Tasks of the scenes, comma-separated (training cycles through them).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [TaskArg::Clearing, TaskArg::Search])]
    task: Vec<TaskArg>,
}

/// The scene flags, read and checked.
pub struct SceneInputs {
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
    pub tasks: Vec<Task>,
}

impl SceneArgs {
    /// Read the config files; the error names the file and what is wrong with it.
    pub fn load(&self) -> Result<SceneInputs, String> {
        Ok(SceneInputs {
            perception: read_config(self.config.as_deref(), PerceptionConfig::validate)?,
            sim: read_config(self.sim_config.as_deref(), SimConfig::validate)?,
            tasks: self.task.iter().map(|&t| t.into()).collect(),
        })
    }
}

/// The TOML config at `path` (missing fields take defaults), checked by `validate`; the
/// defaults without a file.
fn read_config<T, E: Display>(
    path: Option<&Path>,
    validate: impl Fn(&T) -> Result<(), E>,
) -> Result<T, String>
where
    T: DeserializeOwned + Default,
{
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let config: T = toml::from_str(&text).map_err(|e| in_file(path, e))?;
    validate(&config).map_err(|e| in_file(path, e))?;
    Ok(config)
}

fn in_file(path: &Path, error: impl Display) -> String {
    format!("{}: {error}", path.display())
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
    fn bad_options_exit_2_and_other_failures_are_errors() {
        let option = LabError::Options {
            option: "calibration_fraction",
            reason: "must be in (0, 1)".into(),
        };
        let code = lab_failure("train-pairs", option, "training").expect("a bad input");
        assert_eq!(code, ExitCode::from(EXIT_BAD_INPUT));
        let sim = LabError::Sim {
            seed: 1,
            message: "no scene".into(),
        };
        assert!(lab_failure("train-pairs", sim, "training").is_err());
    }
}
