//! The calibrated pair model: two L2-regularised logistic regressions on standardised features,
//! one for the possible direct connections (touching or commonly occluded pairs, where border
//! features exist) and one for all other pairs, each followed by Platt scaling fitted on
//! held-out scenes. Stored as a small JSON text file with the feature list, the standardisation,
//! the weights, the calibration and where the training data came from.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::features::{FEATURE_NAMES, N_FEATURES};

pub const MODEL_FORMAT: &str = "jumble-pair-model";
pub const MODEL_VERSION: u32 = 1;
/// Probabilities are clamped into [P_MIN, 1 - P_MIN]: the MCMC needs 0 < P < 1 (ergodicity).
pub const P_MIN: f32 = 1e-3;

/// Most products of feature pairs a model may use.
pub const MAX_INTERACTIONS: usize = 128;

/// Features whose pairwise products (and squares) the trained model also uses: the colour,
/// junction and border cues whose meaning depends on each other (two colours with a seamless,
/// convex junction can be one compound object; two colours with a depth step are not).
pub const INTERACTION_FEATURES: [&str; 13] = [
    "touching",
    "union_fill",
    "union_flatness",
    "hist_similarity",
    "chroma_distance",
    "normal_dot",
    "coplanarity_cm",
    "union_extent_cm",
    "convexity",
    "border_step_mean_cm",
    "border_occlusion",
    "border_colour",
    "size_log_ratio",
];

/// All products (i <= j) of the [`INTERACTION_FEATURES`], as feature index pairs.
pub fn default_interactions() -> Vec<[u16; 2]> {
    let idx: Vec<u16> = INTERACTION_FEATURES
        .iter()
        .filter_map(|name| FEATURE_NAMES.iter().position(|f| f == name))
        .map(|i| i as u16)
        .collect();
    let mut out = Vec::new();
    for (a, &i) in idx.iter().enumerate() {
        for &j in &idx[a..] {
            out.push([i, j]);
        }
    }
    out
}

/// The shipped default model, trained on the bricks the experiments are played on (by
/// `jumble train-pairs`).
const EMBEDDED: &str = include_str!("../data/pair_model.json");

/// The shipped transfer model, trained on the household catalogue only (`jumble train-pairs
/// --catalogue household`): perception that meets the bricks first at test time.
const EMBEDDED_TRANSFER: &str = include_str!("../data/pair_model_transfer.json");

/// The shipped model for a real Kinect v1 about a metre away (`jumble train-pairs --deployment
/// configs/kinect-v1.toml`): household objects seen by the simulated camera at that distance
/// with its disparity noise and vignetting, segmented as that config segments.
const EMBEDDED_KINECT: &str = include_str!("../data/pair_model_kinect.json");

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    #[error("reading {path}: {message}")]
    Io { path: String, message: String },
    #[error("{source_name}: not a pair model file: {message}")]
    Parse {
        source_name: String,
        message: String,
    },
    #[error("{source_name}: {reason}")]
    Invalid { source_name: String, reason: String },
    #[error("training: {0}")]
    Fit(String),
}

/// One logistic regression on the expanded feature vector x (base features, then the
/// interaction products): P = sigmoid(platt_a * (bias + w . ((x - mean) / scale)) + platt_b).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogisticModel {
    pub mean: Vec<f32>,
    pub scale: Vec<f32>,
    pub weights: Vec<f32>,
    pub bias: f32,
    pub platt_a: f32,
    pub platt_b: f32,
}

impl LogisticModel {
    /// The uncalibrated score (log-odds).
    #[inline]
    pub fn score(&self, x: &[f32]) -> f32 {
        self.score_within(x, f32::INFINITY)
    }

    /// The score with every standardised feature clamped to `[-limit, limit]` training
    /// standard deviations: a pair unlike any the model was trained on (a 30 cm laptop lid
    /// against 3 cm bricks) gets the score of the most extreme pairs it saw, not a linear
    /// extrapolation of it.
    #[inline]
    pub fn score_within(&self, x: &[f32], limit: f32) -> f32 {
        let mut s = self.bias;
        for (k, &xk) in x.iter().enumerate().take(self.weights.len()) {
            s += self.weights[k] * ((xk - self.mean[k]) / self.scale[k]).clamp(-limit, limit);
        }
        s
    }

    #[inline]
    pub fn probability(&self, x: &[f32]) -> f32 {
        self.probability_within(x, f32::INFINITY)
    }

    /// [`LogisticModel::probability`] on features clamped as [`LogisticModel::score_within`].
    #[inline]
    pub fn probability_within(&self, x: &[f32], limit: f32) -> f32 {
        let z = self.platt_a * self.score_within(x, limit) + self.platt_b;
        let p = 1.0 / (1.0 + (-z).exp());
        if p.is_finite() {
            p.clamp(P_MIN, 1.0 - P_MIN)
        } else {
            0.5
        }
    }

    fn check(&self, name: &str, dim: usize) -> Result<(), String> {
        for (field, v) in [
            ("mean", &self.mean),
            ("scale", &self.scale),
            ("weights", &self.weights),
        ] {
            if v.len() != dim {
                return Err(format!(
                    "{name}.{field} has {} entries, the features and interactions make {dim}",
                    v.len()
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}.{field}[{i}] is not finite"));
            }
        }
        if let Some(i) = self.scale.iter().position(|&s| s <= 0.0) {
            return Err(format!("{name}.scale[{i}] must be > 0"));
        }
        for (field, v) in [
            ("bias", self.bias),
            ("platt_a", self.platt_a),
            ("platt_b", self.platt_b),
        ] {
            if !v.is_finite() {
                return Err(format!("{name}.{field} is not finite"));
            }
        }
        Ok(())
    }
}

/// Where a model's training data came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// Scene i of training used simulator seed `seed + i`.
    pub seed: u64,
    pub scenes: u32,
    /// Scenes used to fit the weights and, after them, to fit the Platt calibration.
    pub fit_scenes: u32,
    pub calibration_scenes: u32,
    /// Tasks of the training scenes, cycled.
    pub tasks: Vec<String>,
    /// The simulator catalogue the training scenes were built from (`bricks`, `household` or a
    /// file); files written before it was recorded were trained on the bricks.
    #[serde(default = "bricks")]
    pub catalogue: String,
    pub connected_pairs: u64,
    pub connected_positives: u64,
    pub other_pairs: u64,
    pub other_positives: u64,
    pub l2: f64,
    /// The segmentation the training scenes were cut with (its patches are what the features
    /// describe); absent in files written before it was recorded, which used the defaults of
    /// their time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<crate::PerceptionConfig>,
}

impl TrainingInfo {
    /// The segmentation fields in which `config` differs from the one the model was trained
    /// with (none when that is not recorded). `pair_feature_limit_sd` is not a segmentation
    /// field: it applies the model.
    pub fn segmentation_differences(&self, config: &crate::PerceptionConfig) -> Vec<String> {
        let Some(trained) = &self.segmentation else {
            return Vec::new();
        };
        let fields = |c: &crate::PerceptionConfig| -> Vec<(String, String)> {
            let mut c = c.clone();
            c.pair_feature_limit_sd = 0.0;
            match serde_json::to_value(&c) {
                Ok(serde_json::Value::Object(m)) => m
                    .into_iter()
                    .map(|(k, v)| {
                        // The fields are f32: 0.05, not the f64 0.05000000074505806.
                        let text = match v.as_f64() {
                            Some(x) if v.is_f64() => (x as f32).to_string(),
                            _ => v.to_string(),
                        };
                        (k, text)
                    })
                    .collect(),
                _ => Vec::new(),
            }
        };
        let (a, b) = (fields(trained), fields(config));
        a.iter()
            .zip(&b)
            .filter(|(x, y)| x != y)
            .map(|((k, trained), (_, used))| format!("{k} = {used} (trained with {trained})"))
            .collect()
    }
}

fn bricks() -> String {
    "bricks".into()
}

/// The pair model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairModel {
    pub format: String,
    pub version: u32,
    pub features: Vec<String>,
    /// Products of feature pairs (indices into `features`) appended to the feature vector.
    pub interactions: Vec<[u16; 2]>,
    /// For possible direct connections.
    pub connected: LogisticModel,
    /// For all other pairs.
    pub other: LogisticModel,
    pub training: TrainingInfo,
}

/// Which pair model the learned perception uses: a shipped one by name, or a file. In a config
/// it is one string: `"in-domain"` (the default: trained on the bricks), `"transfer"` (trained
/// on the household catalogue), `"kinect"` (for a real Kinect v1 about a metre away, with
/// `configs/kinect-v1.toml`), or a path to a model JSON file (a path ends in `.json` or
/// contains a `/`, so that a misspelt name is an error, not a missing file).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum PairModelChoice {
    #[default]
    InDomain,
    Transfer,
    Kinect,
    File(std::path::PathBuf),
}

impl PairModelChoice {
    /// The names of the shipped models.
    pub const NAMES: [&'static str; 3] = ["in-domain", "transfer", "kinect"];

    /// Parse a config or command-line value; the error lists the choices.
    pub fn parse(value: &str) -> Result<PairModelChoice, String> {
        match value {
            "in-domain" => Ok(PairModelChoice::InDomain),
            "transfer" => Ok(PairModelChoice::Transfer),
            "kinect" => Ok(PairModelChoice::Kinect),
            path if path.ends_with(".json") || path.contains('/') => {
                Ok(PairModelChoice::File(path.into()))
            }
            other => Err(format!(
                "unknown pair model \"{other}\": choose {}, or a path to a model file (ending \
                 in .json or containing a /)",
                PairModelChoice::NAMES.join(", ")
            )),
        }
    }

    /// The value as a config spells it.
    pub fn name(&self) -> String {
        match self {
            PairModelChoice::InDomain => "in-domain".into(),
            PairModelChoice::Transfer => "transfer".into(),
            PairModelChoice::Kinect => "kinect".into(),
            PairModelChoice::File(path) => path.display().to_string(),
        }
    }

    pub fn is_in_domain(&self) -> bool {
        *self == PairModelChoice::InDomain
    }

    /// Where the model comes from, as an experiment's manifest records it: the embedded file's
    /// path in the repository, or the file given.
    pub fn source(&self) -> String {
        match self {
            PairModelChoice::InDomain => {
                "embedded:services/libs/perception/data/pair_model.json".into()
            }
            PairModelChoice::Transfer => {
                "embedded:services/libs/perception/data/pair_model_transfer.json".into()
            }
            PairModelChoice::Kinect => {
                "embedded:services/libs/perception/data/pair_model_kinect.json".into()
            }
            PairModelChoice::File(path) => path.display().to_string(),
        }
    }

    /// The model file's bytes (what an experiment pins by hash).
    pub fn file_bytes(&self) -> Result<Vec<u8>, ModelError> {
        match self {
            PairModelChoice::InDomain => Ok(EMBEDDED.as_bytes().to_vec()),
            PairModelChoice::Transfer => Ok(EMBEDDED_TRANSFER.as_bytes().to_vec()),
            PairModelChoice::Kinect => Ok(EMBEDDED_KINECT.as_bytes().to_vec()),
            PairModelChoice::File(path) => std::fs::read(path).map_err(|e| ModelError::Io {
                path: path.display().to_string(),
                message: e.to_string(),
            }),
        }
    }

    /// Load and validate the chosen model.
    pub fn load(&self) -> Result<PairModel, ModelError> {
        match self {
            PairModelChoice::InDomain => PairModel::embedded(),
            PairModelChoice::Transfer => PairModel::embedded_transfer(),
            PairModelChoice::Kinect => {
                PairModel::from_json_str(EMBEDDED_KINECT, "embedded pair_model_kinect.json")
            }
            PairModelChoice::File(path) => PairModel::load(path),
        }
    }
}

impl TryFrom<String> for PairModelChoice {
    type Error = String;

    fn try_from(value: String) -> Result<Self, Self::Error> {
        PairModelChoice::parse(&value)
    }
}

impl From<PairModelChoice> for String {
    fn from(choice: PairModelChoice) -> String {
        choice.name()
    }
}

impl std::str::FromStr for PairModelChoice {
    type Err = String;

    fn from_str(value: &str) -> Result<Self, Self::Err> {
        PairModelChoice::parse(value)
    }
}

impl PairModel {
    /// A model that says 0.5 for every pair (all weights zero): for computing features only.
    pub fn neutral() -> PairModel {
        let zero = LogisticModel {
            mean: vec![0.0; N_FEATURES],
            scale: vec![1.0; N_FEATURES],
            weights: vec![0.0; N_FEATURES],
            bias: 0.0,
            platt_a: 1.0,
            platt_b: 0.0,
        };
        PairModel {
            format: MODEL_FORMAT.into(),
            version: MODEL_VERSION,
            features: FEATURE_NAMES.iter().map(|s| s.to_string()).collect(),
            interactions: Vec::new(),
            connected: zero.clone(),
            other: zero,
            training: TrainingInfo {
                seed: 0,
                scenes: 0,
                fit_scenes: 0,
                calibration_scenes: 0,
                tasks: Vec::new(),
                catalogue: bricks(),
                connected_pairs: 0,
                connected_positives: 0,
                other_pairs: 0,
                other_positives: 0,
                l2: 0.0,
                segmentation: None,
            },
        }
    }

    /// The model shipped in `data/pair_model.json` (in-domain: trained on the bricks).
    pub fn embedded() -> Result<PairModel, ModelError> {
        PairModel::from_json_str(EMBEDDED, "embedded pair_model.json")
    }

    /// The shipped model's file, as built into the binary (what an experiment pins by hash).
    pub fn embedded_json() -> &'static str {
        EMBEDDED
    }

    /// The model shipped in `data/pair_model_transfer.json` (trained on household objects).
    pub fn embedded_transfer() -> Result<PairModel, ModelError> {
        PairModel::from_json_str(EMBEDDED_TRANSFER, "embedded pair_model_transfer.json")
    }

    pub fn load(path: &Path) -> Result<PairModel, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        PairModel::from_json_str(&text, &path.display().to_string())
    }

    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        std::fs::write(path, self.to_json_string()).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }

    pub fn to_json_string(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }

    /// Parse and validate; `source_name` names the input in errors.
    pub fn from_json_str(text: &str, source_name: &str) -> Result<PairModel, ModelError> {
        let model: PairModel = serde_json::from_str(text).map_err(|e| ModelError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        model.validate().map_err(|reason| ModelError::Invalid {
            source_name: source_name.to_string(),
            reason,
        })?;
        Ok(model)
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != MODEL_FORMAT {
            return Err(format!(
                "format is {:?}, expected {MODEL_FORMAT:?}",
                self.format
            ));
        }
        if self.version != MODEL_VERSION {
            return Err(format!(
                "version {} is not supported (expected {MODEL_VERSION})",
                self.version
            ));
        }
        self.check_feature_names()?;
        if self.interactions.len() > MAX_INTERACTIONS {
            return Err(format!(
                "{} interactions, at most {MAX_INTERACTIONS}",
                self.interactions.len()
            ));
        }
        if let Some(k) = self
            .interactions
            .iter()
            .position(|p| p.iter().any(|&i| i as usize >= N_FEATURES))
        {
            return Err(format!(
                "interactions[{k}] names a feature index >= {N_FEATURES}"
            ));
        }
        let dim = self.dim();
        self.connected.check("connected", dim)?;
        self.other.check("other", dim)
    }

    /// Length of the expanded feature vector.
    pub fn dim(&self) -> usize {
        N_FEATURES + self.interactions.len()
    }

    /// Write the expanded vector of base features `x` into `out` (length >= [`Self::dim`]).
    pub fn expand(&self, x: &[f32], out: &mut [f32]) {
        out[..N_FEATURES].copy_from_slice(&x[..N_FEATURES]);
        for (k, &[i, j]) in self.interactions.iter().enumerate() {
            out[N_FEATURES + k] = x[i as usize] * x[j as usize];
        }
    }

    fn check_feature_names(&self) -> Result<(), String> {
        if self.features.len() != N_FEATURES
            || self.features.iter().zip(FEATURE_NAMES).any(|(a, b)| a != b)
        {
            return Err(format!(
                "feature list {:?} does not match this build's {:?}",
                self.features, FEATURE_NAMES
            ));
        }
        Ok(())
    }

    /// The model's features are the ones this build computes.
    pub fn check_features(&self) -> Result<(), ModelError> {
        self.validate().map_err(|reason| ModelError::Invalid {
            source_name: "pair model".into(),
            reason,
        })
    }

    /// P(same object) from the base features of a pair.
    #[inline]
    pub fn probability(&self, features: &[f32], connected: bool) -> f32 {
        self.probability_within(features, connected, f32::INFINITY)
    }

    /// P(same object) with every standardised feature and interaction clamped to `limit`
    /// training standard deviations ([`LogisticModel::score_within`]; infinite: no clamp).
    #[inline]
    pub fn probability_within(&self, features: &[f32], connected: bool, limit: f32) -> f32 {
        let mut buf = [0.0f32; N_FEATURES + MAX_INTERACTIONS];
        let dim = self.dim();
        self.expand(features, &mut buf);
        if connected {
            self.connected.probability_within(&buf[..dim], limit)
        } else {
            self.other.probability_within(&buf[..dim], limit)
        }
    }
}

#[inline]
fn sigmoid(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// Fit an L2-regularised logistic regression by Newton's method (IRLS) on standardised features.
/// `x` is row-major (`y.len()` rows of `d` values), `weight` a per-row sample weight (for
/// subsampled classes). The intercept is not regularised. Platt parameters start at (1, 0).
pub fn fit_logistic(
    x: &[f32],
    d: usize,
    y: &[bool],
    weight: &[f32],
    l2: f64,
) -> Result<LogisticModel, ModelError> {
    let n = y.len();
    if n == 0 || x.len() != n * d || weight.len() != n {
        return Err(ModelError::Fit(format!(
            "need rows of {d} features with one label and weight each (got {} values, {n} labels, {} weights)",
            x.len(),
            weight.len()
        )));
    }
    let pos = y.iter().filter(|&&b| b).count();
    if pos == 0 || pos == n {
        return Err(ModelError::Fit(format!(
            "both classes are needed ({pos} positives of {n})"
        )));
    }
    let problem = LogisticProblem::new(x, d, y, weight, l2);
    let mut beta = nalgebra::DVector::<f64>::zeros(d + 1);
    beta[d] = problem.prior_log_odds();
    let mut z = vec![0.0f64; d + 1];
    let mut current = problem.loss(&beta, &mut z);
    for _iter in 0..50 {
        let (h, grad) = problem.newton_system(&beta, &mut z);
        let Some(chol) = h.cholesky() else {
            return Err(ModelError::Fit("singular Hessian".into()));
        };
        let step = chol.solve(&grad);
        // Halve the step until the loss does not increase (plain Newton can overshoot on
        // nearly separable data).
        let mut t = 1.0;
        let mut accepted = false;
        for _halving in 0..30 {
            let trial = &beta - t * &step;
            let l = problem.loss(&trial, &mut z);
            if l.is_finite() && l <= current {
                beta = trial;
                current = l;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted || (t * step.amax()) < 1e-7 {
            break;
        }
    }
    if beta.iter().any(|b| !b.is_finite()) {
        return Err(ModelError::Fit("weights diverged".into()));
    }
    Ok(LogisticModel {
        mean: problem.mean.iter().map(|&m| m as f32).collect(),
        scale: problem.scale.iter().map(|&s| s as f32).collect(),
        weights: (0..d).map(|k| beta[k] as f32).collect(),
        bias: beta[d] as f32,
        platt_a: 1.0,
        platt_b: 0.0,
    })
}

/// The penalised logistic regression on weighted, standardised rows: coefficients
/// `beta[..d]` on the features, `beta[d]` the intercept.
struct LogisticProblem<'a> {
    x: &'a [f32],
    d: usize,
    y: &'a [bool],
    weight: &'a [f32],
    wsum: f64,
    /// Weighted column means and standard deviations (1 for a constant column).
    mean: Vec<f64>,
    scale: Vec<f64>,
    /// The L2 penalty, per unit of total sample weight so that it does not depend on the data
    /// size.
    lambda: f64,
}

impl<'a> LogisticProblem<'a> {
    fn new(x: &'a [f32], d: usize, y: &'a [bool], weight: &'a [f32], l2: f64) -> Self {
        let wsum: f64 = weight.iter().map(|&w| w as f64).sum();
        let mut mean = vec![0.0f64; d];
        let mut var = vec![0.0f64; d];
        for (r, &w) in weight.iter().enumerate() {
            for k in 0..d {
                mean[k] += w as f64 * x[r * d + k] as f64 / wsum;
            }
        }
        for (r, &w) in weight.iter().enumerate() {
            for k in 0..d {
                let e = x[r * d + k] as f64 - mean[k];
                var[k] += w as f64 * e * e / wsum;
            }
        }
        let scale = var
            .iter()
            .map(|&v| if v.sqrt() > 1e-6 { v.sqrt() } else { 1.0 })
            .collect();
        LogisticProblem {
            x,
            d,
            y,
            weight,
            wsum,
            mean,
            scale,
            lambda: l2 * wsum,
        }
    }

    /// Log-odds of the weighted positive fraction: the intercept to start from.
    fn prior_log_odds(&self) -> f64 {
        let prior = (self
            .y
            .iter()
            .zip(self.weight)
            .filter(|(b, _)| **b)
            .map(|(_, &w)| w as f64)
            .sum::<f64>()
            / self.wsum)
            .clamp(1e-6, 1.0 - 1e-6);
        (prior / (1.0 - prior)).ln()
    }

    /// Row `r` standardised into `z[..d]`, with `z[d] = 1` for the intercept; returns the score
    /// `beta . z`.
    #[inline]
    fn score(&self, beta: &nalgebra::DVector<f64>, r: usize, z: &mut [f64]) -> f64 {
        let d = self.d;
        let row = &self.x[r * d..(r + 1) * d];
        for (k, (zk, &xk)) in z.iter_mut().zip(row).enumerate() {
            *zk = (xk as f64 - self.mean[k]) / self.scale[k];
        }
        z[d] = 1.0;
        (0..=d).map(|k| beta[k] * z[k]).sum()
    }

    /// Penalised negative log-likelihood, for the step-size control of the damped Newton steps.
    fn loss(&self, beta: &nalgebra::DVector<f64>, z: &mut [f64]) -> f64 {
        let mut total = 0.0;
        for r in 0..self.y.len() {
            let s = self.score(beta, r, z);
            // log(1 + e^s) - y s, computed stably.
            let softplus = if s > 0.0 {
                s + (-s).exp().ln_1p()
            } else {
                s.exp().ln_1p()
            };
            total += self.weight[r] as f64 * (softplus - if self.y[r] { s } else { 0.0 });
        }
        let penalty: f64 = (0..self.d).map(|k| beta[k] * beta[k]).sum();
        total + 0.5 * self.lambda * penalty
    }

    /// Hessian and gradient of [`Self::loss`] at `beta` (a tiny ridge on the intercept keeps
    /// the Hessian positive definite).
    fn newton_system(
        &self,
        beta: &nalgebra::DVector<f64>,
        z: &mut [f64],
    ) -> (nalgebra::DMatrix<f64>, nalgebra::DVector<f64>) {
        let (d, dim) = (self.d, self.d + 1);
        let mut h = nalgebra::DMatrix::<f64>::zeros(dim, dim);
        let mut grad = nalgebra::DVector::<f64>::zeros(dim);
        for r in 0..self.y.len() {
            let p = sigmoid(self.score(beta, r, z));
            let w = self.weight[r] as f64;
            let resid = w * (p - if self.y[r] { 1.0 } else { 0.0 });
            let curv = w * (p * (1.0 - p)).max(1e-10);
            for i in 0..dim {
                grad[i] += resid * z[i];
                let ci = curv * z[i];
                for j in i..dim {
                    h[(i, j)] += ci * z[j];
                }
            }
        }
        for i in 0..dim {
            for j in 0..i {
                h[(i, j)] = h[(j, i)];
            }
        }
        for k in 0..d {
            grad[k] += self.lambda * beta[k];
            h[(k, k)] += self.lambda;
        }
        h[(d, d)] += 1e-9 * self.wsum;
        (h, grad)
    }
}

/// Platt scaling: fit (a, b) in P = sigmoid(a s + b) on held-out scores with Platt's smoothed
/// targets, by Newton's method. Returns (1, 0) when the data cannot support a fit.
pub fn fit_platt(scores: &[f32], y: &[bool], weight: &[f32]) -> (f32, f32) {
    let np: f64 = y
        .iter()
        .zip(weight)
        .filter(|(b, _)| **b)
        .map(|(_, &w)| w as f64)
        .sum();
    let nn: f64 = y
        .iter()
        .zip(weight)
        .filter(|(b, _)| !**b)
        .map(|(_, &w)| w as f64)
        .sum();
    if np <= 0.0 || nn <= 0.0 {
        return (1.0, 0.0);
    }
    let t_pos = (np + 1.0) / (np + 2.0);
    let t_neg = 1.0 / (nn + 2.0);
    let loss = |a: f64, b: f64| -> f64 {
        let mut total = 0.0;
        for ((&s, &yy), &w) in scores.iter().zip(y).zip(weight) {
            let z = a * s as f64 + b;
            let t = if yy { t_pos } else { t_neg };
            let softplus = if z > 0.0 {
                z + (-z).exp().ln_1p()
            } else {
                z.exp().ln_1p()
            };
            total += w as f64 * (softplus - t * z);
        }
        total
    };
    let (mut a, mut b) = (1.0f64, 0.0f64);
    let mut current = loss(a, b);
    for _ in 0..100 {
        let (mut g0, mut g1, mut h00, mut h01, mut h11) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for ((&s, &yy), &w) in scores.iter().zip(y).zip(weight) {
            let s = s as f64;
            let w = w as f64;
            let p = sigmoid(a * s + b);
            let t = if yy { t_pos } else { t_neg };
            let r = w * (p - t);
            let c = w * (p * (1.0 - p)).max(1e-12);
            g0 += r * s;
            g1 += r;
            h00 += c * s * s;
            h01 += c * s;
            h11 += c;
        }
        h00 += 1e-9;
        h11 += 1e-9;
        let det = h00 * h11 - h01 * h01;
        if det.abs() < 1e-18 {
            break;
        }
        let da = (h11 * g0 - h01 * g1) / det;
        let db = (h00 * g1 - h01 * g0) / det;
        let mut t = 1.0;
        let mut accepted = false;
        for _halving in 0..30 {
            let l = loss(a - t * da, b - t * db);
            if l.is_finite() && l <= current {
                a -= t * da;
                b -= t * db;
                current = l;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted || t * da.abs().max(db.abs()) < 1e-9 {
            break;
        }
    }
    if a.is_finite() && b.is_finite() && a > 0.0 {
        (a as f32, b as f32)
    } else {
        (1.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy(n: usize) -> (Vec<f32>, Vec<bool>, Vec<f32>) {
        // Label = feature 0 > 0 with noise from feature 1; other features constant.
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let a = ((i * 7919) % 1000) as f32 / 500.0 - 1.0;
            let b = ((i * 104_729) % 1000) as f32 / 1000.0 - 0.5;
            let mut row = [0.0f32; N_FEATURES];
            row[0] = a;
            row[1] = b;
            x.extend_from_slice(&row);
            y.push(a + 0.3 * b > 0.0);
        }
        (x, y, vec![1.0; n])
    }

    #[test]
    fn logistic_fit_separates_and_platt_keeps_order() {
        let (x, y, w) = toy(2000);
        let m = fit_logistic(&x, N_FEATURES, &y, &w, 1e-4).expect("fit");
        let mut correct = 0;
        for (r, &label) in y.iter().enumerate() {
            let p = m.probability(&x[r * N_FEATURES..(r + 1) * N_FEATURES]);
            correct += usize::from((p > 0.5) == label);
        }
        assert!(correct > 1950, "{correct}");
        assert!(m.weights[0] > 0.0 && m.weights[1] > 0.0);
        let scores: Vec<f32> = (0..y.len())
            .map(|r| m.score(&x[r * N_FEATURES..(r + 1) * N_FEATURES]))
            .collect();
        let (a, _b) = fit_platt(&scores, &y, &w);
        assert!(a > 0.0);
    }

    #[test]
    fn a_clamped_score_stops_at_the_limit_and_leaves_typical_pairs_alone() {
        let m = LogisticModel {
            mean: vec![1.0, 0.0],
            scale: vec![2.0, 1.0],
            weights: vec![1.0, -0.5],
            bias: 0.25,
            platt_a: 1.0,
            platt_b: 0.0,
        };
        // Within three standard deviations nothing changes.
        let typical = [3.0, -1.0];
        assert_eq!(m.score_within(&typical, 3.0), m.score(&typical));
        // Feature 0 at (41 - 1) / 2 = 20 sd counts as 3; feature 1 at -10 sd as -3.
        let far = [41.0, -10.0];
        assert!((m.score(&far) - (0.25 + 20.0 + 5.0)).abs() < 1e-5);
        assert!((m.score_within(&far, 3.0) - (0.25 + 3.0 + 1.5)).abs() < 1e-5);
        assert!(m.probability_within(&far, 3.0) < m.probability(&far));
    }

    #[test]
    fn fit_rejects_one_class() {
        let (x, _, w) = toy(10);
        assert!(fit_logistic(&x, N_FEATURES, &[true; 10], &w, 1e-3).is_err());
        assert!(fit_logistic(&x[..5], N_FEATURES, &[true; 10], &w, 1e-3).is_err());
    }

    #[test]
    fn model_file_round_trip_and_errors() {
        let m = PairModel::embedded().expect("shipped model parses");
        let text = m.to_json_string();
        assert_eq!(PairModel::from_json_str(&text, "t").expect("round trip"), m);
        let bad = text.replacen("\"touching\"", "\"touchy\"", 1);
        assert!(matches!(
            PairModel::from_json_str(&bad, "t"),
            Err(ModelError::Invalid { .. })
        ));
        let bad = text.replacen("\"format\"", "\"formt\"", 1);
        assert!(matches!(
            PairModel::from_json_str(&bad, "t"),
            Err(ModelError::Parse { .. })
        ));
        let mut broken = m.clone();
        broken.connected.scale[3] = 0.0;
        let e = PairModel::from_json_str(&broken.to_json_string(), "t").expect_err("zero scale");
        assert!(e.to_string().contains("connected.scale[3]"), "{e}");
        assert!(matches!(
            PairModel::load(Path::new("/nonexistent/model.json")),
            Err(ModelError::Io { .. })
        ));
    }

    #[test]
    fn the_shipped_models_load_and_differ_in_what_they_were_trained_on() {
        let in_domain = PairModelChoice::InDomain.load().expect("in-domain model");
        let transfer = PairModelChoice::Transfer.load().expect("transfer model");
        let kinect = PairModelChoice::Kinect.load().expect("kinect model");
        assert_eq!(in_domain, PairModel::embedded().unwrap());
        assert_eq!(in_domain.training.catalogue, "bricks");
        assert_eq!(transfer.training.catalogue, "household");
        assert_eq!(kinect.training.catalogue, "household-room");
        assert_ne!(in_domain.connected, transfer.connected);
        assert_ne!(transfer.connected, kinect.connected);
        let seeds = |t: &TrainingInfo| t.seed..t.seed + u64::from(t.scenes);
        let ranges = [&in_domain, &transfer, &kinect].map(|m| seeds(&m.training));
        for (i, a) in ranges.iter().enumerate() {
            for b in &ranges[i + 1..] {
                assert!(
                    a.end <= b.start || b.end <= a.start,
                    "{a:?} and {b:?} overlap"
                );
            }
        }
        // The kinect model records the segmentation it was trained on; the older two do not.
        let segmentation = kinect.training.segmentation.as_ref().expect("recorded");
        assert!(segmentation.thin_patch_width > 0.0);
        assert!(transfer.training.segmentation.is_none());
        let bytes = PairModelChoice::NAMES.map(|n| {
            PairModelChoice::parse(n)
                .and_then(|c| c.file_bytes().map_err(|e| e.to_string()))
                .expect("shipped")
        });
        assert!(bytes[0] != bytes[1] && bytes[1] != bytes[2] && bytes[0] != bytes[2]);
        assert!(
            PairModelChoice::Kinect
                .source()
                .ends_with("pair_model_kinect.json")
        );
    }

    #[test]
    fn a_segmentation_other_than_the_trained_one_is_named_field_by_field() {
        let mut training = PairModel::neutral().training;
        let config = crate::PerceptionConfig::default();
        assert!(
            training.segmentation_differences(&config).is_empty(),
            "not recorded"
        );
        training.segmentation = Some(config.clone());
        assert!(training.segmentation_differences(&config).is_empty());
        // Clamping the features applies the model; it is not a segmentation change.
        let clamped = crate::PerceptionConfig {
            pair_feature_limit_sd: 3.0,
            ..config.clone()
        };
        assert!(training.segmentation_differences(&clamped).is_empty());
        let other = crate::PerceptionConfig {
            thin_patch_width: 6.0,
            min_patch_pixels: 50,
            seam_colour_distance: 0.05,
            ..config
        };
        assert_eq!(
            training.segmentation_differences(&other),
            vec![
                "min_patch_pixels = 50 (trained with 30)".to_string(),
                "seam_colour_distance = 0.05 (trained with 0)".to_string(),
                "thin_patch_width = 6 (trained with 0)".to_string()
            ]
        );
    }

    #[test]
    fn pair_model_choice_names_the_shipped_models_and_refuses_a_typo() {
        assert_eq!(PairModelChoice::default(), PairModelChoice::InDomain);
        for (text, choice) in [
            ("in-domain", PairModelChoice::InDomain),
            ("transfer", PairModelChoice::Transfer),
            ("kinect", PairModelChoice::Kinect),
            ("model.json", PairModelChoice::File("model.json".into())),
            ("runs/model", PairModelChoice::File("runs/model".into())),
        ] {
            let parsed: PairModelChoice =
                serde_json::from_str(&format!("\"{text}\"")).expect("a choice");
            assert_eq!(parsed, choice);
            assert_eq!(
                serde_json::to_string(&parsed).unwrap(),
                format!("\"{text}\"")
            );
        }
        let err = serde_json::from_str::<PairModelChoice>("\"tranfser\"")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown pair model \"tranfser\"")
                && err.contains("in-domain, transfer, kinect"),
            "{err}"
        );
        let missing = PairModelChoice::File("/nonexistent/model.json".into());
        assert!(matches!(missing.load(), Err(ModelError::Io { .. })));
        assert!(matches!(missing.file_bytes(), Err(ModelError::Io { .. })));
    }
}

/// Fuzzing of the pair model file (proptest; `JUMBLE_FUZZ_CASES` raises the case count, see the
/// README's "Fuzzing"): the shipped models with values replaced, keys deleted or added, arrays
/// grown or shrunk, bytes overwritten or cut. The property: a file is loaded or refused with an
/// error naming it, never a panic; a loaded model gives every pair a probability in
/// `[P_MIN, 1 - P_MIN]` and the perception accepts it.
#[cfg(test)]
mod fuzz {
    use super::*;
    use crate::features::N_FEATURES;
    use jumble_types::fixtures::{self, Edit, edit_json, fuzz_config};
    use proptest::prelude::*;

    fn edits() -> impl Strategy<Value = Vec<Edit>> {
        proptest::collection::vec(fixtures::edit(), 1..4)
    }

    fn check(text: &str, features: &[f32]) -> Result<(), TestCaseError> {
        match PairModel::from_json_str(text, "fuzz.json") {
            Ok(model) => {
                for connected in [false, true] {
                    for limit in [f32::INFINITY, 3.0] {
                        let p = model.probability_within(features, connected, limit);
                        prop_assert!((P_MIN..=1.0 - P_MIN).contains(&p), "probability {}", p);
                    }
                }
                let perception = crate::Perception::new(crate::PerceptionConfig::default(), model);
                prop_assert!(perception.is_ok(), "{:?}", perception.err());
            }
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.json: "), "{}", e),
        }
        Ok(())
    }

    fn features() -> impl Strategy<Value = Vec<f32>> {
        let value = prop_oneof![
            4 => -10.0f32..10.0,
            1 => Just(f32::MAX),
            1 => Just(-f32::MAX),
            1 => Just(0.0f32),
        ];
        proptest::collection::vec(value, N_FEATURES)
    }

    proptest! {
        #![proptest_config(fuzz_config(300))]

        #[test]
        fn fuzz_pair_model_mutated(
            which in 0usize..3,
            edits in edits(),
            flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..2),
            cut in prop_oneof![4 => Just(usize::MAX), 1 => any::<usize>()],
            features in features(),
        ) {
            let shipped = [EMBEDDED, EMBEDDED_TRANSFER, EMBEDDED_KINECT][which];
            check(shipped, &features)?;
            let mut value: serde_json::Value = serde_json::from_str(shipped).expect("JSON");
            edit_json(&mut value, &edits);
            let mut bytes = value.to_string().into_bytes();
            for (at, b) in flips {
                let n = bytes.len();
                bytes[at % n] = b;
            }
            if cut != usize::MAX {
                bytes.truncate(cut % (bytes.len() + 1));
            }
            check(&String::from_utf8_lossy(&bytes), &features)?;
        }
    }
}
