//! The statistics of the experiments (issue 10): per-method summaries and the rank tests the
//! paper reports, defined as SciPy 1.17 and scikit-posthocs 0.19 define them so that a result
//! can be checked against those libraries to 1e-6 (`fixtures/reference.json`, made by
//! `fixtures/generate.py`).
//!
//! | item | definition | paper |
//! |------|------------|-------|
//! | [`describe`] | n, mean, `mean ± t(0.975, n−1)·s/√n`, median | Figs. 12, 15 (bars, CIs) |
//! | [`MannWhitney`] | `scipy.stats.mannwhitneyu`, default `method="auto"` | Fig. 12: one-sided p |
//! | [`Kruskal`] | `scipy.stats.kruskal` (tie-corrected H, chi-square p) | Fig. 15 |
//! | [`Conover`] | `scikit_posthocs.posthoc_conover`, raw and `p_adjust="holm"` | Fig. 15 post hoc |
//! | [`Wilcoxon`] | `scipy.stats.wilcoxon(a, b)`, defaults | paired scenes (beyond the paper) |
//! | [`Friedman`] | `scipy.stats.friedmanchisquare` | paired scenes (beyond the paper) |
//! | [`CalibrationBuilder`] | reliability table, ECE (count-weighted bin gap), Brier, log loss | model diagnostics |
//!
//! Where SciPy returns NaN the value is `None` (`null` in JSON), and the field's doc says when
//! that happens. Where SciPy raises, the functions return a [`StatsError`]. The functions
//! refuse non-finite values: SciPy's tests are not defined on them either. The edges:
//!
//! - every value tied: Mann–Whitney p = 1 (as SciPy); Kruskal–Wallis H and p, Conover's p and
//!   (every scene tied) Friedman's statistic and p are `None`. SciPy computes 0/0 there and
//!   returns NaN, or ±inf when round-off leaves its numerator a few ulps from zero; `None` is
//!   the honest answer to both;
//! - every group a single value: Conover's p is `None` (no degrees of freedom; SciPy NaN);
//! - groups each constant but different: Conover's variance term is zero up to round-off, and
//!   the arithmetic follows scikit-posthocs' step by step so that its p-values (0 to within
//!   1e-20, or 1 for equal groups) come out the same;
//! - Wilcoxon with every difference zero: p = 1 with at most 13 scenes (SciPy's permutation
//!   test), `None` with more (SciPy's normal approximation divides 0 by 0); a single scene with
//!   a zero difference is [`StatsError::SingleZeroDifference`] (SciPy raises).
//!
//! Agreement measured on `fixtures/reference.json` (111 cases, 4 071 numbers): every number
//! within 1e-9 of SciPy's (absolute up to 1, relative beyond); the test asserts 1e-6.
//!
//! The crate is plain computation: no I/O; the `jumble stats` command and the experiment
//! report read the files.
mod calibration;
mod describe;
mod kruskal;
mod mann_whitney;
mod markdown;
mod rank;
mod wilcoxon;

use serde::{Deserialize, Serialize};

pub use calibration::{Calibration, CalibrationBuilder, ReliabilityBin};
pub use describe::{Summary, describe, median};
pub use kruskal::{Conover, Kruskal};
pub use mann_whitney::MannWhitney;
pub use wilcoxon::{Friedman, Wilcoxon, WilcoxonMethod};

/// One method's values (rewards), in a fixed order when the analysis is paired.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Group {
    pub method: String,
    pub values: Vec<f64>,
}

/// A method's [`Summary`] under its name (flattened in JSON: `method, n, mean, ci95, median`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    #[serde(flatten)]
    pub summary: Summary,
}

/// The independent-samples analysis: the schema of issue 10's `jumble stats --json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Analysis {
    /// In the order of the groups given.
    pub methods: Vec<MethodSummary>,
    /// One row per unordered pair, `a` before `b` in the given order.
    pub mann_whitney: Vec<MannWhitney>,
    /// Present with three or more groups.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kruskal: Option<Kruskal>,
    /// Present with three or more groups; pairs in the order of `mann_whitney`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conover: Option<Vec<Conover>>,
}

/// The paired analysis: scene k of every group is the same scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    /// The number of scenes (every group's length).
    pub scenes: usize,
    /// One row per unordered pair, `a` before `b` in the given order; differences `a − b`.
    pub wilcoxon: Vec<Wilcoxon>,
    /// Present with three or more groups.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friedman: Option<Friedman>,
}

/// Why the groups cannot be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("the tests compare two or more methods, got {0}")]
    TooFewGroups(usize),
    #[error("method {0:?} has no values")]
    EmptyGroup(String),
    #[error("method {0:?} appears twice")]
    DuplicateMethod(String),
    #[error("method {method:?}: value {index} is {value}, not a finite number")]
    NonFinite {
        method: String,
        index: usize,
        value: f64,
    },
    #[error(
        "paired tests need the same scenes for every method: {method:?} has {len} values, \
         {first:?} has {expected}"
    )]
    UnequalLengths {
        method: String,
        len: usize,
        first: String,
        expected: usize,
    },
    #[error(
        "Wilcoxon test of {a:?} against {b:?}: a single scene whose difference is zero has no \
         signed-rank test (SciPy's permutation test needs two or more scenes)"
    )]
    SingleZeroDifference { a: String, b: String },
}

/// Two or more non-empty groups with distinct names and finite values.
fn validate(groups: &[Group]) -> Result<(), StatsError> {
    if groups.len() < 2 {
        return Err(StatsError::TooFewGroups(groups.len()));
    }
    for (i, g) in groups.iter().enumerate() {
        if groups[..i].iter().any(|other| other.method == g.method) {
            return Err(StatsError::DuplicateMethod(g.method.clone()));
        }
        if g.values.is_empty() {
            return Err(StatsError::EmptyGroup(g.method.clone()));
        }
        if let Some((index, &value)) = g.values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(StatsError::NonFinite {
                method: g.method.clone(),
                index,
                value,
            });
        }
    }
    Ok(())
}

/// Every unordered pair of indices, `i < j`, in order.
fn pairs(k: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..k).flat_map(move |i| (i + 1..k).map(move |j| (i, j)))
}

/// The independent-samples analysis of two or more groups: summaries, Mann–Whitney U for every
/// pair, and with three or more groups Kruskal–Wallis and Conover's post hoc test.
pub fn analyze(groups: &[Group]) -> Result<Analysis, StatsError> {
    validate(groups)?;
    let methods = groups
        .iter()
        .map(|g| MethodSummary {
            method: g.method.clone(),
            summary: describe(&g.values),
        })
        .collect();
    let mann_whitney = pairs(groups.len())
        .map(|(i, j)| {
            let (a, b) = (&groups[i], &groups[j]);
            let (u, p_greater, p_two_sided, exact) =
                mann_whitney::mann_whitney(&a.values, &b.values);
            MannWhitney {
                a: a.method.clone(),
                b: b.method.clone(),
                u,
                p_greater,
                p_two_sided,
                exact,
            }
        })
        .collect();
    let (kruskal, conover) = if groups.len() >= 3 {
        let values: Vec<&[f64]> = groups.iter().map(|g| g.values.as_slice()).collect();
        let rows = kruskal::conover(&values)
            .into_iter()
            .map(|(i, j, p, p_holm)| Conover {
                a: groups[i].method.clone(),
                b: groups[j].method.clone(),
                p,
                p_holm,
            })
            .collect();
        (Some(kruskal::kruskal(&values)), Some(rows))
    } else {
        (None, None)
    };
    Ok(Analysis {
        methods,
        mann_whitney,
        kruskal,
        conover,
    })
}

/// The paired analysis of two or more groups of equal length, value k of each being scene k:
/// the Wilcoxon signed-rank test for every pair, and Friedman's test with three or more.
pub fn paired(groups: &[Group]) -> Result<Paired, StatsError> {
    validate(groups)?;
    let first = &groups[0];
    if let Some(g) = groups.iter().find(|g| g.values.len() != first.values.len()) {
        return Err(StatsError::UnequalLengths {
            method: g.method.clone(),
            len: g.values.len(),
            first: first.method.clone(),
            expected: first.values.len(),
        });
    }
    let mut rows = Vec::new();
    for (i, j) in pairs(groups.len()) {
        let (a, b) = (&groups[i], &groups[j]);
        let (statistic, r_plus, p, method) = wilcoxon::wilcoxon(&a.values, &b.values).map_err(
            |wilcoxon::SingleZeroDifference| StatsError::SingleZeroDifference {
                a: a.method.clone(),
                b: b.method.clone(),
            },
        )?;
        rows.push(Wilcoxon {
            a: a.method.clone(),
            b: b.method.clone(),
            statistic,
            r_plus,
            p,
            method,
        });
    }
    let friedman = (groups.len() >= 3).then(|| {
        let values: Vec<&[f64]> = groups.iter().map(|g| g.values.as_slice()).collect();
        wilcoxon::friedman(&values)
    });
    Ok(Paired {
        scenes: first.values.len(),
        wilcoxon: rows,
        friedman,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(method: &str, values: &[f64]) -> Group {
        Group {
            method: method.to_owned(),
            values: values.to_vec(),
        }
    }

    #[test]
    fn two_groups_serialize_without_kruskal_and_conover() {
        let analysis = analyze(&[group("x", &[1.0, 2.0]), group("y", &[3.0])]).unwrap();
        let json = serde_json::to_value(&analysis).unwrap();
        let mut keys: Vec<&String> = json.as_object().unwrap().keys().collect();
        keys.sort();
        assert_eq!(keys, ["mann_whitney", "methods"]);
        let row = &json["mann_whitney"][0];
        let mut fields: Vec<&String> = row.as_object().unwrap().keys().collect();
        fields.sort();
        assert_eq!(fields, ["a", "b", "p_greater", "p_two_sided", "u"]);
        assert_eq!(json["methods"][0]["ci95"].as_array().unwrap().len(), 2);
        assert_eq!(json["methods"][1]["method"], "y");
    }

    #[test]
    fn three_groups_have_every_pair_in_the_given_order() {
        let groups = [
            group("c", &[1.0, 2.0, 3.0]),
            group("a", &[2.0, 3.0, 4.0]),
            group("b", &[5.0, 6.0]),
        ];
        let analysis = analyze(&groups).unwrap();
        let mw: Vec<(&str, &str)> = analysis
            .mann_whitney
            .iter()
            .map(|r| (r.a.as_str(), r.b.as_str()))
            .collect();
        assert_eq!(mw, [("c", "a"), ("c", "b"), ("a", "b")]);
        let conover = analysis.conover.unwrap();
        let co: Vec<(&str, &str)> = conover
            .iter()
            .map(|r| (r.a.as_str(), r.b.as_str()))
            .collect();
        assert_eq!(co, mw);
        assert!(analysis.kruskal.unwrap().h.is_some());
    }

    #[test]
    fn bad_groups_are_refused_with_the_reason() {
        assert_eq!(
            analyze(&[group("x", &[1.0])]),
            Err(StatsError::TooFewGroups(1))
        );
        assert_eq!(
            analyze(&[group("x", &[1.0]), group("y", &[])]),
            Err(StatsError::EmptyGroup("y".into()))
        );
        assert_eq!(
            analyze(&[group("x", &[1.0]), group("x", &[2.0])]),
            Err(StatsError::DuplicateMethod("x".into()))
        );
        let err = analyze(&[group("x", &[1.0, f64::NAN]), group("y", &[2.0])]).unwrap_err();
        assert!(err.to_string().contains("value 1 is NaN"), "{err}");
        let err = paired(&[group("x", &[1.0, 2.0]), group("y", &[2.0])]).unwrap_err();
        assert!(err.to_string().contains("\"y\" has 1 values"), "{err}");
        let err = paired(&[group("x", &[1.0]), group("y", &[1.0])]).unwrap_err();
        assert!(matches!(err, StatsError::SingleZeroDifference { .. }));
    }
}
