//! Every number of `fixtures/reference.json` (SciPy and scikit-posthocs, made by
//! `fixtures/generate.py`) against jumble-stats.
//!
//! Tolerance: `|ours − reference| ≤ 1e-6 · max(1, |reference|)`, that is absolute for values up
//! to 1 (every p-value, the CI bounds of small rewards) and relative for larger statistics
//! (U, H, W, large means). A `null` in the reference (SciPy's NaN) must be `None` here.
use jumble_stats::{Group, analyze, paired};
use serde_json::Value;

const REFERENCE: &str = include_str!("../fixtures/reference.json");
const TOLERANCE: f64 = 1e-6;

/// Compares two numbers (or a number and `null`) and records a mismatch under `what`.
struct Checker {
    failures: Vec<String>,
    compared: usize,
}

impl Checker {
    fn number(&mut self, what: &str, ours: Option<f64>, expected: &Value) {
        self.compared += 1;
        let ok = match (ours, expected.as_f64()) {
            (None, None) => expected.is_null(),
            (Some(a), Some(e)) => (a - e).abs() <= TOLERANCE * e.abs().max(1.0),
            _ => false,
        };
        if !ok {
            self.failures
                .push(format!("{what}: ours {ours:?}, reference {expected}"));
        }
    }

    fn name(&mut self, what: &str, ours: &str, expected: &Value) {
        if expected.as_str() != Some(ours) {
            self.failures
                .push(format!("{what}: ours {ours:?}, reference {expected}"));
        }
    }
}

fn groups(case: &Value) -> Vec<Group> {
    case["groups"]
        .as_array()
        .expect("groups")
        .iter()
        .map(|g| Group {
            method: g["method"].as_str().expect("method").to_owned(),
            values: g["values"]
                .as_array()
                .expect("values")
                .iter()
                .map(|v| v.as_f64().expect("a number"))
                .collect(),
        })
        .collect()
}

fn check_analysis(c: &mut Checker, name: &str, groups: &[Group], expected: &Value) {
    let ours = analyze(groups).unwrap_or_else(|err| panic!("{name}: {err}"));
    let methods = expected["methods"].as_array().expect("methods");
    assert_eq!(ours.methods.len(), methods.len(), "{name}");
    for (m, e) in ours.methods.iter().zip(methods) {
        let what = format!("{name} {}", m.method);
        c.name(&what, &m.method, &e["method"]);
        assert_eq!(Some(m.summary.n as u64), e["n"].as_u64(), "{what}");
        c.number(&format!("{what} mean"), Some(m.summary.mean), &e["mean"]);
        c.number(
            &format!("{what} ci lo"),
            Some(m.summary.ci95[0]),
            &e["ci95"][0],
        );
        c.number(
            &format!("{what} ci hi"),
            Some(m.summary.ci95[1]),
            &e["ci95"][1],
        );
        c.number(
            &format!("{what} median"),
            Some(m.summary.median),
            &e["median"],
        );
    }
    let rows = expected["mann_whitney"].as_array().expect("mann_whitney");
    assert_eq!(ours.mann_whitney.len(), rows.len(), "{name}");
    for (r, e) in ours.mann_whitney.iter().zip(rows) {
        let what = format!("{name} MWU {} {}", r.a, r.b);
        c.name(&what, &r.a, &e["a"]);
        c.name(&what, &r.b, &e["b"]);
        c.number(&format!("{what} u"), Some(r.u), &e["u"]);
        c.number(
            &format!("{what} p_greater"),
            Some(r.p_greater),
            &e["p_greater"],
        );
        c.number(
            &format!("{what} p_two"),
            Some(r.p_two_sided),
            &e["p_two_sided"],
        );
    }
    match (&ours.kruskal, expected.get("kruskal")) {
        (None, None) => {}
        (Some(k), Some(e)) => {
            c.number(&format!("{name} H"), k.h, &e["h"]);
            c.number(&format!("{name} kruskal p"), k.p, &e["p"]);
        }
        (ours, e) => panic!("{name}: kruskal ours {ours:?}, reference {e:?}"),
    }
    match (&ours.conover, expected.get("conover")) {
        (None, None) => {}
        (Some(rows), Some(e)) => {
            let e = e.as_array().expect("conover");
            assert_eq!(rows.len(), e.len(), "{name}");
            for (r, e) in rows.iter().zip(e) {
                let what = format!("{name} conover {} {}", r.a, r.b);
                c.name(&what, &r.a, &e["a"]);
                c.name(&what, &r.b, &e["b"]);
                c.number(&format!("{what} p"), r.p, &e["p"]);
                c.number(&format!("{what} p_holm"), r.p_holm, &e["p_holm"]);
            }
        }
        (ours, e) => panic!("{name}: conover ours {ours:?}, reference {e:?}"),
    }
}

fn check_paired(c: &mut Checker, name: &str, groups: &[Group], expected: &Value) {
    if expected.get("error").is_some() {
        assert!(
            paired(groups).is_err(),
            "{name}: SciPy raises, we must refuse"
        );
        return;
    }
    let ours = paired(groups).unwrap_or_else(|err| panic!("{name}: {err}"));
    assert_eq!(
        Some(ours.scenes as u64),
        expected["scenes"].as_u64(),
        "{name}"
    );
    let rows = expected["wilcoxon"].as_array().expect("wilcoxon");
    assert_eq!(ours.wilcoxon.len(), rows.len(), "{name}");
    for (r, e) in ours.wilcoxon.iter().zip(rows) {
        let what = format!("{name} wilcoxon {} {}", r.a, r.b);
        c.name(&what, &r.a, &e["a"]);
        c.name(&what, &r.b, &e["b"]);
        c.number(
            &format!("{what} statistic"),
            Some(r.statistic),
            &e["statistic"],
        );
        c.number(&format!("{what} r_plus"), Some(r.r_plus), &e["r_plus"]);
        c.number(&format!("{what} p"), r.p, &e["p"]);
    }
    match (&ours.friedman, expected.get("friedman")) {
        (None, None) => {}
        (Some(f), Some(e)) => {
            c.number(&format!("{name} friedman"), f.statistic, &e["statistic"]);
            c.number(&format!("{name} friedman p"), f.p, &e["p"]);
        }
        (ours, e) => panic!("{name}: friedman ours {ours:?}, reference {e:?}"),
    }
}

#[test]
fn every_reference_value_is_matched_to_1e_minus_6() {
    let reference: Value = serde_json::from_str(REFERENCE).expect("reference.json parses");
    let cases = reference["cases"].as_array().expect("cases");
    assert!(cases.len() >= 100, "the fixture has {} cases", cases.len());
    let mut checker = Checker {
        failures: Vec::new(),
        compared: 0,
    };
    for case in cases {
        let name = case["name"].as_str().expect("name");
        let groups = groups(case);
        check_analysis(&mut checker, name, &groups, &case["analysis"]);
        if let Some(expected) = case.get("paired") {
            check_paired(&mut checker, name, &groups, expected);
        }
    }
    assert!(
        checker.failures.is_empty(),
        "{} of {} numbers differ:\n{}",
        checker.failures.len(),
        checker.compared,
        checker.failures.join("\n")
    );
    assert!(checker.compared > 2000, "only {} numbers", checker.compared);
}

#[test]
fn the_fixture_covers_every_regime() {
    let reference: Value = serde_json::from_str(REFERENCE).expect("reference.json parses");
    let cases = reference["cases"].as_array().expect("cases");
    let mut exact = 0;
    let mut asymptotic = 0;
    let mut methods_seen = std::collections::BTreeSet::new();
    for case in cases {
        let groups = groups(case);
        methods_seen.insert(groups.len());
        for r in analyze(&groups).expect("analysable").mann_whitney {
            if r.exact {
                exact += 1;
            } else {
                asymptotic += 1;
            }
        }
    }
    assert!(
        exact >= 20 && asymptotic >= 20,
        "{exact} exact, {asymptotic} asymptotic"
    );
    assert_eq!(methods_seen.into_iter().collect::<Vec<_>>(), [2, 3, 4, 5]);
}
