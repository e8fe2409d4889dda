//! The grasp success model fitted to simulated grasps and its calibration
//! (`jumble calibrate-grasps`).
//!
//! The dataset is [`crate::grasps`]'s. Scene i uses seed `seed + i` and task
//! `tasks[i % tasks.len()]`; the last `holdout_fraction` of the scenes are held out. The fit
//! ([`crate::logistic`]) is the grasp model's own form: success = quality x
//! logistic(intercept + slope * occlusion + width terms + quality terms, one of which is whether
//! the target fits between the open fingers), over grasps the planner's blocked-way check lets
//! through and the gripper can make (wider than the minimum width); the report scores each
//! model's `GraspModel::success_of` on the held-out grasps that are not blocked (the ones the
//! planner chooses among; a grasp narrower than the minimum is in them and gets 0 from the
//! fitted model).

use std::collections::BTreeMap;
use std::ops::Range;

use jumble_grasp::{GraspModel, GraspModelConfig, OcclusionModel, QualityModel, WidthModel};
use jumble_stats::{Calibration, CalibrationBuilder};
use jumble_types::Task;
use serde::Serialize;

use crate::LabError;
use crate::grasps::{CollectOptions, GraspCollector, GraspSample};
use crate::logistic::{self, Example, LogisticFit};
use crate::scene::check_seed_range;

/// Default first seed of the grasp scenes.
pub const DEFAULT_GRASP_SEED: u64 = 6_000_000;

/// Seeds the grasp fit must not use: the perception's evaluation and tuning scenes
/// (2,000,000 and up) and the experiments' evaluation scenes (3,000,000 and up).
pub const RESERVED_SEEDS: Range<u64> = 2_000_000..4_000_000;

/// Bins of the expected calibration error and the reliability diagram.
pub const BINS: usize = 10;

/// Names of the fitted weights, in order.
pub const FEATURES: [&str; 6] = [
    "intercept",
    "occlusion",
    "width_per_cm",
    "narrow_per_cm",
    "quality_loss",
    "unfit",
];

#[derive(Clone, Debug)]
pub struct CalibrateOptions {
    pub scenes: u32,
    pub seed: u64,
    pub tasks: Vec<Task>,
    /// Fraction of the scenes (the last ones) held out from the fit.
    pub holdout_fraction: f64,
    /// Ridge penalty per example on the non-constant weights.
    pub l2: f64,
    /// The width model's fixed parts: reference width, hinge knot, minimum width (m).
    pub reference_width: f32,
    pub narrow_below: f32,
    pub min_width: f32,
    pub collect: CollectOptions,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        let width = WidthModel::default();
        CalibrateOptions {
            scenes: 400,
            seed: DEFAULT_GRASP_SEED,
            tasks: vec![Task::Clearing, Task::Search],
            holdout_fraction: 0.25,
            l2: 1e-4,
            reference_width: width.reference_width,
            narrow_below: width.narrow_below,
            min_width: width.min_width,
            collect: CollectOptions::default(),
        }
    }
}

impl CalibrateOptions {
    /// Scenes held out (at least one, and at least one left to fit on).
    pub fn holdout_scenes(&self) -> u32 {
        ((f64::from(self.scenes) * self.holdout_fraction).ceil() as u32)
            .clamp(1, self.scenes.saturating_sub(1).max(1))
    }

    /// The error names the first bad option.
    pub fn check(&self) -> Result<(), LabError> {
        let bad = |option, reason: String| Err(LabError::Options { option, reason });
        if self.scenes < 2 {
            return bad("scenes", "at least 2 (fit and held-out scenes)".into());
        }
        let end = check_seed_range(self.seed, self.scenes, &self.tasks)?;
        if self.seed < RESERVED_SEEDS.end && RESERVED_SEEDS.start < end {
            return bad(
                "seed",
                format!(
                    "seeds {}..{end} overlap {}..{}, the perception's and the experiments' \
                     evaluation seeds; use e.g. {DEFAULT_GRASP_SEED}",
                    self.seed, RESERVED_SEEDS.start, RESERVED_SEEDS.end
                ),
            );
        }
        if !(self.holdout_fraction > 0.0 && self.holdout_fraction < 1.0) {
            return bad("holdout_fraction", "must be in (0, 1)".into());
        }
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return bad("l2", "must be finite and >= 0".into());
        }
        if let Some(ms) = self.collect.mcmc_budget_ms
            && !(ms.is_finite() && ms > 0.0)
        {
            return bad(
                "mcmc_budget_ms",
                "must be a positive number of milliseconds".into(),
            );
        }
        if self.collect.grasps_per_scene == 0 {
            return bad("grasps_per_scene", "at least 1".into());
        }
        let config = self.fitted_config(&[0.0; FEATURES.len()]);
        config.validate().map_err(|e| LabError::Options {
            option: "min_width",
            reason: e.to_string(),
        })
    }

    /// The width model's fixed parts with the given per-cm weights.
    fn width(&self, per_cm: f64, narrow_per_cm: f64) -> WidthModel {
        WidthModel {
            per_cm,
            narrow_per_cm,
            reference_width: self.reference_width,
            narrow_below: self.narrow_below,
            min_width: self.min_width,
        }
    }

    /// The collection's grasp model with the success terms of `weights` ([`FEATURES`]).
    pub fn fitted_config(&self, weights: &[f64; FEATURES.len()]) -> GraspModelConfig {
        GraspModelConfig {
            occlusion: OcclusionModel {
                intercept: weights[0],
                slope: weights[1],
            },
            width: self.width(weights[2], weights[3]),
            quality: QualityModel {
                slope: weights[4],
                unfit: weights[5],
            },
            ..self.collect.grasp.clone()
        }
    }

    /// The fit's features of one grasp (the logit is their dot product with [`FEATURES`]).
    fn features(&self, s: &GraspSample) -> Vec<f64> {
        let cm = |m: f32| f64::from(m) * 100.0;
        vec![
            1.0,
            f64::from(s.occlusion.clamp(0.0, 1.0)),
            cm(s.width) - cm(self.reference_width),
            (cm(self.narrow_below) - cm(s.width)).max(0.0),
            1.0 - f64::from(s.quality.clamp(0.0, 1.0)),
            if s.fits { 0.0 } else { 1.0 },
        ]
    }
}

/// Calibration of `predicted` against `outcomes` (paired in order; the longer slice's extra
/// entries are ignored) over [`BINS`] equal-width bins; all zeros and no bins for no grasps.
/// Out-of-range predictions are treated as [`CalibrationBuilder::add`] says.
pub fn calibration(predicted: &[f64], outcomes: &[bool]) -> Calibration {
    let mut builder = CalibrationBuilder::new(BINS);
    for (&p, &y) in predicted.iter().zip(outcomes) {
        builder.add(p, y);
    }
    builder.finish()
}

/// One success model and its calibration on the fit's and the held-out grasps.
#[derive(Clone, Debug, Serialize)]
pub struct ModelScore {
    pub name: String,
    pub occlusion: OcclusionModel,
    pub width: WidthModel,
    pub quality: QualityModel,
    pub train: Calibration,
    pub held_out: Calibration,
}

/// Counts of the dataset.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DatasetCounts {
    pub grasps: usize,
    pub train: usize,
    pub held_out: usize,
    /// Grasps the planner's blocked-way check refuses (every model predicts 0), and how many
    /// of them the arm lifted anyway.
    pub blocked: usize,
    pub blocked_lifted: usize,
    /// Grasps not blocked whose target does not fit between the open fingers, and how many of
    /// them the arm lifted.
    pub unfit: usize,
    pub unfit_lifted: usize,
    /// Grasps narrower than the minimum width, and how many the arm lifted.
    pub narrow: usize,
    pub narrow_lifted: usize,
    /// The arm's outcomes by name.
    pub outcomes: BTreeMap<String, usize>,
}

#[derive(Clone, Debug, Serialize)]
pub struct CalibrationReport {
    pub scenes: u32,
    pub seed: u64,
    pub held_out_scenes: u32,
    pub tasks: Vec<String>,
    pub counts: DatasetCounts,
    pub features: Vec<String>,
    pub fit: LogisticFit,
    /// The prior (invented) model, the current defaults, the fitted model.
    pub models: Vec<ModelScore>,
}

impl CalibrationReport {
    /// The fitted model's score (the last).
    pub fn fitted(&self) -> &ModelScore {
        &self.models[self.models.len() - 1]
    }
}

/// Collect the grasps of `opts.scenes` scenes; `progress` gets one line per scene.
pub fn collect(
    opts: &CalibrateOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<GraspSample>, LabError> {
    opts.check()?;
    let mut collector = GraspCollector::new(opts.collect.clone())?;
    let mut all = Vec::new();
    for i in 0..opts.scenes {
        let seed = opts.seed + u64::from(i);
        let task = opts.tasks[i as usize % opts.tasks.len()];
        let grasps = collector.scene(task, seed)?;
        let lifted = grasps.iter().filter(|g| g.succeeded).count();
        progress(&format!(
            "{task:?} scene {}/{} seed {seed}: {} grasps, {lifted} lifted",
            i + 1,
            opts.scenes,
            grasps.len()
        ));
        all.extend(grasps);
    }
    Ok(all)
}

/// Fit on the training scenes of `samples` (collected with `opts`) and score the prior, the
/// default and the fitted model on both parts.
pub fn fit_and_score(
    opts: &CalibrateOptions,
    samples: &[GraspSample],
) -> Result<CalibrationReport, LabError> {
    opts.check()?;
    let holdout_start = opts.seed + u64::from(opts.scenes - opts.holdout_scenes());
    let (train, held_out): (Vec<&GraspSample>, Vec<&GraspSample>) =
        samples.iter().partition(|s| s.scene_seed < holdout_start);
    let examples: Vec<Example> = train
        .iter()
        .filter(|s| !s.blocked && s.width >= opts.min_width)
        .map(|s| Example {
            x: opts.features(s),
            q: f64::from(s.quality.clamp(1e-3, 1.0)),
            y: s.succeeded,
        })
        .collect();
    let fit = logistic::fit(&examples, opts.l2).ok_or_else(|| LabError::Options {
        option: "scenes",
        reason: format!(
            "{} usable training grasps cannot be fitted; use more scenes",
            examples.len()
        ),
    })?;
    let weights: [f64; FEATURES.len()] =
        fit.weights
            .clone()
            .try_into()
            .map_err(|_| LabError::Options {
                option: "scenes",
                reason: "the fit returned the wrong number of weights".into(),
            })?;
    let prior = GraspModelConfig {
        occlusion: OcclusionModel::PRIOR,
        width: WidthModel::NONE,
        quality: QualityModel::NONE,
        ..opts.collect.grasp.clone()
    };
    let default = GraspModelConfig {
        occlusion: OcclusionModel::default(),
        width: WidthModel::default(),
        quality: QualityModel::default(),
        ..opts.collect.grasp.clone()
    };
    let models = [
        ("prior", prior),
        ("default", default),
        ("fitted", opts.fitted_config(&weights)),
    ]
    .into_iter()
    .map(|(name, config)| score(name, config, &train, &held_out))
    .collect::<Result<Vec<_>, _>>()?;
    let mut counts = DatasetCounts {
        grasps: samples.len(),
        train: train.len(),
        held_out: held_out.len(),
        ..Default::default()
    };
    for s in samples {
        *counts.outcomes.entry(s.outcome.clone()).or_default() += 1;
        if s.blocked {
            counts.blocked += 1;
            counts.blocked_lifted += usize::from(s.succeeded);
        } else if !s.fits {
            counts.unfit += 1;
            counts.unfit_lifted += usize::from(s.succeeded);
        }
        if s.width < opts.min_width {
            counts.narrow += 1;
            counts.narrow_lifted += usize::from(s.succeeded);
        }
    }
    Ok(CalibrationReport {
        scenes: opts.scenes,
        seed: opts.seed,
        held_out_scenes: opts.holdout_scenes(),
        tasks: opts.tasks.iter().map(|t| t.name().to_string()).collect(),
        counts,
        features: FEATURES.iter().map(|f| f.to_string()).collect(),
        fit,
        models,
    })
}

/// One model's predictions on the grasps that are not blocked, scored.
fn score(
    name: &str,
    config: GraspModelConfig,
    train: &[&GraspSample],
    held_out: &[&GraspSample],
) -> Result<ModelScore, LabError> {
    let model = GraspModel::new(config.clone()).map_err(|e| LabError::Options {
        option: "grasp",
        reason: e.to_string(),
    })?;
    let part = |samples: &[&GraspSample]| {
        let (p, y): (Vec<f64>, Vec<bool>) = samples
            .iter()
            .filter(|s| !s.blocked)
            .map(|s| {
                let p = model.success_of(s.quality, s.occlusion, s.width, s.fits);
                (f64::from(p), s.succeeded)
            })
            .unzip();
        calibration(&p, &y)
    };
    Ok(ModelScore {
        name: name.to_string(),
        occlusion: config.occlusion,
        width: config.width,
        quality: config.quality,
        train: part(train),
        held_out: part(held_out),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The count of the bin starting at `lo`, `None` when the bin is empty (not listed).
    fn bin_count(c: &Calibration, lo: f64) -> Option<u64> {
        c.bins.iter().find(|b| b.lo == lo).map(|b| b.count)
    }

    #[test]
    fn ece_and_brier_of_known_inputs() {
        // Two bins: 0.25 predicted for outcomes 1, 0 (rate 0.5), 0.85 for 1, 1 (rate 1).
        let c = calibration(&[0.25, 0.25, 0.85, 0.85], &[true, false, true, true]);
        assert_eq!(c.count, 4);
        assert!(
            (c.ece - (0.5 * 0.25 + 0.5 * 0.15)).abs() < 1e-12,
            "{}",
            c.ece
        );
        let brier = (0.75f64.powi(2) + 0.25f64.powi(2) + 2.0 * 0.15f64.powi(2)) / 4.0;
        assert!((c.brier - brier).abs() < 1e-12, "{}", c.brier);
        let ll = -(0.25f64.ln() + 0.75f64.ln() + 2.0 * 0.85f64.ln()) / 4.0;
        assert!((c.log_loss - ll).abs() < 1e-12);
        assert!((c.mean_predicted - 0.55).abs() < 1e-12 && (c.observed - 0.75).abs() < 1e-12);
        // Only the two filled bins of the ten are listed.
        assert_eq!(c.bins.len(), 2);
        assert_eq!(bin_count(&c, 0.2), Some(2));
        assert_eq!(bin_count(&c, 0.8), Some(2));
        assert_eq!(c.bins[1].observed, 1.0);
        assert_eq!(c.bins[1].hi, 0.9);
        // A perfect forecaster of certain outcomes has no error; p = 1 lands in the last bin.
        let perfect = calibration(&[1.0, 0.0], &[true, false]);
        assert_eq!((perfect.ece, perfect.brier), (0.0, 0.0));
        assert_eq!(bin_count(&perfect, 0.9), Some(1));
        assert_eq!(bin_count(&perfect, 0.0), Some(1));
        let none = calibration(&[], &[]);
        assert_eq!((none.count, none.ece, none.bins.len()), (0, 0.0, 0));
        // Unpaired predictions are not scored.
        assert_eq!(calibration(&[0.5, 0.5, 0.5], &[true]).count, 1);
    }

    #[test]
    fn reserved_and_bad_options_are_refused() {
        let opts = |f: fn(&mut CalibrateOptions)| {
            let mut o = CalibrateOptions::default();
            f(&mut o);
            o.check()
        };
        let option = |r: Result<(), LabError>| match r {
            Err(LabError::Options { option, .. }) => option,
            other => panic!("{other:?}"),
        };
        assert!(opts(|_| {}).is_ok());
        assert_eq!(option(opts(|o| o.seed = 3_000_000)), "seed");
        assert_eq!(option(opts(|o| o.seed = 1_999_999)), "seed");
        assert_eq!(option(opts(|o| o.scenes = 1)), "scenes");
        assert_eq!(
            option(opts(|o| o.holdout_fraction = 1.0)),
            "holdout_fraction"
        );
        assert_eq!(option(opts(|o| o.min_width = 0.05)), "min_width");
    }

    /// Outcomes drawn from a known model of occlusion and width: the fit is better calibrated
    /// than the prior, and narrow grasps get low success.
    #[test]
    fn the_fit_beats_the_prior_on_data_from_a_known_model() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3);
        let opts = CalibrateOptions {
            scenes: 100,
            narrow_below: 0.01,
            ..Default::default()
        };
        let samples: Vec<GraspSample> = (0..4000)
            .map(|i| {
                let occ = rng.random::<f32>();
                let width = rng.random_range(0.002..0.035f32);
                let z =
                    1.0 - 2.0 * f64::from(occ) - 4.0 * (1.0 - f64::from(width) * 100.0).max(0.0);
                let y = rng.random::<f64>() < jumble_grasp::logistic(z);
                GraspSample::synthetic(opts.seed + i / 40, occ, width, y)
            })
            .collect();
        let report = fit_and_score(&opts, &samples).expect("fit");
        assert!(report.fit.converged);
        let [prior, _, fitted] = &report.models[..] else {
            panic!("three models")
        };
        // A perfectly calibrated model scores an ECE of about 0.04 on the ~1,000 held-out
        // grasps in 10 bins from sampling noise alone; the prior is far worse.
        assert!(fitted.held_out.ece < 0.08, "{}", fitted.held_out.ece);
        assert!(fitted.held_out.ece < prior.held_out.ece / 2.0);
        assert!(fitted.held_out.brier < prior.held_out.brier);
        let w = &report.fit.weights;
        assert!(
            (w[1] + 2.0).abs() < 0.4 && (w[3] + 4.0).abs() < 1.0,
            "{w:?}"
        );
        assert_eq!(report.counts.grasps, 4000);
        assert_eq!(report.counts.train + report.counts.held_out, 4000);
    }
}
