//! Fuzzing of the configuration file (proptest; `JUMBLE_FUZZ_CASES` raises the case counts, see
//! the README's "Fuzzing"), and the value mutators the other file fuzzers of this crate share.
//!
//! The default configuration, serialized to TOML, has its values replaced (NaN, infinities,
//! negative, zero, huge, wrong types), keys deleted or unknown keys added; random text is read
//! too. The property: loading never panics and every refusal is bad input (exit 2); a
//! configuration that loads round-trips through TOML and can be used by what it configures --
//! the budgets and timeouts become deadlines, the supervisor's delays, the simulated camera,
//! the grasp model, the perception -- without a panic or an error.

use crate::config::JumbleConfig;
use crate::error::Exit;
use jumble_ipc::harness::Budget;
use jumble_types::fixtures;
pub(crate) use jumble_types::fixtures::{Edit, edit_json, fuzz_config};
use proptest::prelude::*;
use std::time::Duration;

pub(crate) fn edits(max: usize) -> impl Strategy<Value = Vec<Edit>> {
    proptest::collection::vec(fixtures::edit(), 1..=max)
}

fn toml_special(k: usize) -> toml::Value {
    use toml::Value::*;
    let all = [
        Float(f64::NAN),
        Float(f64::INFINITY),
        Float(f64::NEG_INFINITY),
        Float(-1.0),
        Float(0.0),
        Float(-0.0),
        Float(1e300),
        Float(-1e300),
        Float(1e-300),
        Float(0.5),
        Float(1.5),
        Float(1e12),
        Integer(0),
        Integer(1),
        Integer(-1),
        Integer(2),
        Integer(65_536),
        Integer(i64::from(u32::MAX) + 1),
        Integer(i64::MAX),
        Integer(i64::MIN),
        String("x".into()),
        String(std::string::String::new()),
        Boolean(true),
        Array(vec![]),
        Array(vec![Float(1.0)]),
        Table(toml::Table::new()),
    ];
    all[k % all.len()].clone()
}

/// Node `n` (wrapped) of `value` in document order, with its parent; the root counts.
fn nth_toml<'a>(value: &'a mut toml::Value, n: &mut usize) -> Option<&'a mut toml::Value> {
    if *n == 0 {
        return Some(value);
    }
    *n -= 1;
    match value {
        toml::Value::Table(t) => t.iter_mut().find_map(|(_, v)| nth_toml(v, n)),
        toml::Value::Array(a) => a.iter_mut().find_map(|v| nth_toml(v, n)),
        _ => None,
    }
}

fn count_toml(value: &toml::Value) -> usize {
    1 + match value {
        toml::Value::Table(t) => t.values().map(count_toml).sum(),
        toml::Value::Array(a) => a.iter().map(count_toml).sum(),
        _ => 0,
    }
}

pub(crate) fn edit_toml(root: &mut toml::Value, edits: &[Edit]) {
    for e in edits {
        let count = count_toml(root);
        let node = |n: usize| n % count;
        match *e {
            Edit::Set(n, k) => {
                // Never the root: a document is a table.
                let mut at = 1 + node(n) % (count - 1).max(1);
                if let Some(v) = nth_toml(root, &mut at) {
                    *v = toml_special(k);
                }
            }
            Edit::Delete(n) => {
                let mut at = node(n);
                match nth_toml(root, &mut at) {
                    Some(toml::Value::Table(t)) => {
                        if let Some(key) = t.keys().nth(n % t.len().max(1)).cloned() {
                            t.remove(&key);
                        }
                    }
                    Some(toml::Value::Array(a)) if !a.is_empty() => {
                        a.pop();
                    }
                    _ => {}
                }
            }
            Edit::Unknown(n) => {
                let mut at = node(n);
                if let Some(toml::Value::Table(t)) = nth_toml(root, &mut at) {
                    t.insert("no_such_key".into(), toml::Value::Integer(1));
                }
            }
            Edit::Repeat(n) => {
                let mut at = node(n);
                if let Some(toml::Value::Array(a)) = nth_toml(root, &mut at) {
                    let v = a.last().cloned().unwrap_or(toml::Value::Float(0.5));
                    a.push(v);
                }
            }
        }
    }
}

/// What the processes do with their sections at start and per frame, short of IPC: every
/// budget and timeout becomes a deadline, the supervisor's delays and window durations, the
/// simulated camera and the grasp model are built, the perception takes its configuration.
fn use_config(c: &JumbleConfig) {
    // The sampler's MCMC deadline, the planner's budget and its POMDP solver's reserve
    // (`policy::plan_pomdp`), the arm timeout of control, the supervisor's window.
    let _ = Budget::start(c.sampler.budget_ms).deadline(c.sampler.publish_reserve_ms, 1.0);
    let _ = Budget::start(c.planner.budget_ms).deadline(0.0, 0.0);
    let _ = Budget::start(c.sensor.budget_ms).deadline(0.0, 0.0);
    let _ = Duration::from_secs_f64(c.planner.pomdp.reserve_ms.max(0.0) / 1e3);
    let _ = Duration::from_secs_f64(c.control.arm_timeout_ms / 1e3);
    let _ = Duration::from_secs_f64(c.supervisor.restart_window_s);
    for k in 0..70 {
        assert!(c.supervisor.delay(k) <= Duration::from_millis(c.supervisor.max_restart_delay_ms));
    }
    let camera = jumble_sim::Camera::from_config(&c.sim);
    assert!(
        camera.is_ok(),
        "a valid [sim] makes no camera: {:?}",
        camera.err()
    );
    let grasp = jumble_grasp::GraspModel::new(c.planner.grasp.clone());
    assert!(grasp.is_ok());
    let perception = c.sampler.segmentation.validate();
    assert!(
        perception.is_ok(),
        "[sampler.segmentation]: {:?}",
        perception.err()
    );
    // What `jumble run` writes into a run directory reads back as the same configuration.
    let text = c.to_toml().expect("a loaded config serializes");
    let back: JumbleConfig = toml::from_str(&text).expect("its own TOML parses");
    back.validate().expect("and validates");
    assert_eq!(back.to_toml().expect("serializes"), text);
}

/// `text` as a config file: loaded or refused as bad input, and usable when loaded.
fn check_config_text(text: &str) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("jumble.toml");
    std::fs::write(&path, text).expect("write config");
    match JumbleConfig::load(Some(&path)) {
        Ok(config) => use_config(&config),
        Err(e) => {
            let message = format!("{:#}", e.error);
            prop_assert!(e.exit == Exit::BadInput, "not bad input: {}", message);
            prop_assert!(!message.is_empty());
        }
    }
    Ok(())
}

fn default_toml() -> toml::Value {
    let text = JumbleConfig::default()
        .to_toml()
        .expect("defaults serialize");
    toml::from_str(&text).expect("defaults parse")
}

proptest! {
    #![proptest_config(fuzz_config(300))]

    /// The default configuration with values replaced, keys deleted or unknown keys added.
    #[test]
    fn fuzz_config_mutated(edits in edits(4)) {
        let mut value = default_toml();
        edit_toml(&mut value, &edits);
        let text = toml::to_string(&value).expect("a TOML value serializes");
        check_config_text(&text)?;
    }

    /// Random text, and the default configuration with bytes overwritten or cut short.
    #[test]
    fn fuzz_config_bytes(
        random in proptest::collection::vec(any::<u8>(), 0..200),
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..3),
        cut in any::<usize>(),
    ) {
        check_config_text(&String::from_utf8_lossy(&random))?;
        let mut bytes = JumbleConfig::default().to_toml().expect("serialize").into_bytes();
        for (at, b) in flips {
            let n = bytes.len();
            bytes[at % n] = b;
        }
        bytes.truncate(cut % (bytes.len() + 1));
        check_config_text(&String::from_utf8_lossy(&bytes))?;
    }
}
