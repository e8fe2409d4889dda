//! The one configuration file of a deployment (TOML). Every process reads the same file and
//! takes its own section; unknown keys anywhere are an error that names them.

use crate::error::{BadInput, CliError};
use anyhow::Context;
use jumble_control::ControlConfig;
use jumble_planner::policy::PlannerConfig;
use jumble_sampler::SamplerConfig;
use jumble_sensor::SensorConfig;
use jumble_sim::SimConfig;
use jumble_types::Task;
use jumble_types::messages::{MAX_HEIGHT, MAX_WIDTH};
use jumble_types::services::Deployment;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `--task clearing|search`: [`Task`] as a command-line value (clap's `ValueEnum` cannot be
/// implemented on a type of another crate).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TaskArg {
    Clearing,
    Search,
}

impl From<TaskArg> for Task {
    fn from(task: TaskArg) -> Task {
        match task {
            TaskArg::Clearing => Task::Clearing,
            TaskArg::Search => Task::Search,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// `task = "clearing"` or `"search"`.
    pub task: Task,
    pub episodes: u32,
    pub seed: u64,
    /// An episode that has not ended after this long is cut off (and reported).
    pub episode_timeout_s: f64,
    /// Write a PNG per step into `frames/`.
    pub frames: bool,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            task: Task::Clearing,
            episodes: 3,
            // Seed 1's scenes are the shipped pair model's training scenes; 2 is the tuning
            // range.
            seed: 2,
            episode_timeout_s: 120.0,
            frames: true,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JumbleConfig {
    pub deployment: Deployment,
    pub experiment: ExperimentConfig,
    pub sim: SimConfig,
    pub sensor: SensorConfig,
    pub sampler: SamplerConfig,
    pub planner: PlannerConfig,
    pub control: ControlConfig,
}

impl JumbleConfig {
    /// The defaults, or the file when one is given. Every failure is bad input: the file
    /// cannot be read, is not TOML of these sections, or holds a value out of range.
    pub fn load(path: Option<&Path>) -> Result<Self, CliError> {
        let config = match path {
            None => JumbleConfig::default(),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("read config {}", p.display()))
                    .bad_input()?;
                toml::from_str(&text)
                    .map_err(|e| anyhow::anyhow!("config {}: {e}", p.display()))
                    .bad_input()?
            }
        };
        config.validate().bad_input()?;
        Ok(config)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.deployment
            .check()
            .map_err(|e| anyhow::anyhow!("config [deployment]: {e}"))?;
        self.sim
            .validate()
            .map_err(|e| anyhow::anyhow!("config [sim]: {e}"))?;
        let positive = |v: f64, what: &str| -> anyhow::Result<()> {
            anyhow::ensure!(
                v.is_finite() && v > 0.0,
                "config {what} must be a positive number of milliseconds, got {v}"
            );
            Ok(())
        };
        positive(self.sampler.budget_ms, "[sampler] budget_ms")?;
        let [width, height] = self.sampler.frame_size;
        anyhow::ensure!(
            (1..=MAX_WIDTH).contains(&width) && (1..=MAX_HEIGHT).contains(&height),
            "config [sampler] frame_size {:?} must be at least 1 x 1 and at most the wire's \
             {MAX_WIDTH} x {MAX_HEIGHT} pixels",
            self.sampler.frame_size
        );
        positive(self.planner.budget_ms, "[planner] budget_ms")?;
        positive(self.sensor.budget_ms, "[sensor] budget_ms")?;
        positive(self.sensor.republish_ms, "[sensor] republish_ms")?;
        positive(self.control.arm_timeout_ms, "[control] arm_timeout_ms")?;
        positive(
            self.control.action_max_age_ms,
            "[control] action_max_age_ms",
        )?;
        positive(
            self.experiment.episode_timeout_s * 1e3,
            "[experiment] episode_timeout_s",
        )?;
        anyhow::ensure!(
            self.control.max_opening > 0.0
                && self.control.max_opening <= self.sim.arm.max_opening + 1e-6,
            "config [control] max_opening {} must be positive and at most the arm's {}",
            self.control.max_opening,
            self.sim.arm.max_opening
        );
        jumble_grasp::GraspModel::new(self.planner.grasp.clone())
            .map_err(|e| anyhow::anyhow!("config [planner.grasp]: {e}"))?;
        anyhow::ensure!(
            self.planner.pomdp.max_iterations != Some(0),
            "config [planner.pomdp] max_iterations must be at least 1 (leave it out to plan \
             until the budget ends)"
        );
        self.planner
            .colour
            .validate()
            .map_err(|e| anyhow::anyhow!("config [planner.colour]: {e}"))?;
        Ok(())
    }

    pub fn to_toml(&self) -> anyhow::Result<String> {
        toml::to_string_pretty(self).context("serialise config")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = JumbleConfig::default();
        let text = c.to_toml().expect("serialise");
        let back: JumbleConfig = toml::from_str(&text).expect("parse");
        assert_eq!(back, c);
        back.validate().expect("defaults are valid");
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        assert!(toml::from_str::<JumbleConfig>("[sampler]\nbudget = 3\n").is_err());
        let mut c = JumbleConfig::default();
        c.sampler.budget_ms = -1.0;
        assert!(c.validate().is_err());
        let mut c = JumbleConfig::default();
        c.control.max_opening = 0.2;
        assert!(c.validate().is_err());
        for size in [[0, 480], [640, 0], [MAX_WIDTH + 1, 480]] {
            let mut c = JumbleConfig::default();
            c.sampler.frame_size = size;
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("[sampler] frame_size"), "{e}");
        }
        let mut c = JumbleConfig::default();
        c.sampler.frame_size = [1280, 1024];
        c.validate().expect("the wire's largest frame");
        let text = c.to_toml().unwrap();
        assert!(text.contains("frame_size"), "{text}");
        assert_eq!(toml::from_str::<JumbleConfig>(&text).unwrap(), c);
        assert!(
            !JumbleConfig::default()
                .to_toml()
                .unwrap()
                .contains("frame_size")
        );
        let mut c = JumbleConfig::default();
        c.planner.pomdp.max_iterations = Some(0);
        assert!(c.validate().is_err());
        c.planner.pomdp.max_iterations = Some(1);
        c.validate().expect("a cap of one iteration is valid");
    }
}
