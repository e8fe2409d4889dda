//! `jumble sample`: sample object compositions for a problem file (paper Algorithms 1-3).
//!
//! The problem is JSON `{"n": 5, "p_same": [[...n floats...], ...n rows], "edges": [[0, 1], ...]}`
//! (`p_same` symmetric with entries in (0, 1), diagonal ignored; `edges` the possible direct
//! connections). The output is JSON
//! `{"compositions": [{"labels": [0, 0, 1, 2, 2], "weight": 0.0005}, ...], "stats": {...}}`
//! with canonical labels (numbered in order of first appearance) and one entry per pruned
//! chain state (identical compositions are not merged). Exit code 2 for a bad problem file or
//! bad options.
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::error::{BadInput, CliError, CliResult};
use anyhow::Context;
use jumble_composition::{
    Composition, CompositionSampler, ProblemFile, SampleResult, SamplerConfig, SamplerStats,
};
use serde::Serialize;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Problem file (JSON: n, p_same, edges).
    #[arg(long)]
    problem: PathBuf,
    /// |H|: compositions to return (the chain is pruned evenly to this many).
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// N_ESS: stop once the minimum ESS over connections reaches this.
    #[arg(long, default_value_t = 200.0)]
    ess: f64,
    /// N_START: CFTP starting states.
    #[arg(long, default_value_t = 100)]
    starts: usize,
    /// T_MAX: most chain states drawn after CFTP.
    #[arg(long, default_value_t = 131_072)]
    t_max: usize,
    /// Random seed (equal seeds give equal output).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Time budget in milliseconds: return what has been sampled when it runs out.
    #[arg(long)]
    budget_ms: Option<f64>,
    /// Output file (default: standard output).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The output document; `stats` is the sampler's statistics (`min_ess`, `coalesced`,
/// `elapsed_ms`, `samples_drawn`, the time split, ...) plus `samples`, the number of chain
/// states drawn.
#[derive(Serialize)]
struct Output<'a> {
    compositions: &'a [Composition],
    stats: OutputStats<'a>,
}

#[derive(Serialize)]
struct OutputStats<'a> {
    samples: usize,
    #[serde(flatten)]
    sampler: &'a SamplerStats,
}

pub fn run(args: Args) -> CliResult {
    let text = std::fs::read_to_string(&args.problem)
        .with_context(|| format!("cannot read problem file {}", args.problem.display()))
        .bad_input()?;
    let file: ProblemFile = serde_json::from_str(&text)
        .map_err(|e| {
            anyhow::anyhow!(
                "{}: not a valid problem file ({e}); expected {{\"n\": N, \"p_same\": [[...], ...], \"edges\": [[a, b], ...]}}",
                args.problem.display()
            )
        })
        .bad_input()?;
    let problem = file
        .into_problem()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.problem.display()))
        .bad_input()?;
    let config = SamplerConfig {
        samples: args.samples,
        n_ess: args.ess,
        n_start: args.starts,
        t_max: args.t_max,
        seed: args.seed,
        ..SamplerConfig::default()
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("bad option: {e}"))
        .bad_input()?;
    let deadline = match args.budget_ms {
        None => None,
        Some(ms) if (0.0..1e9).contains(&ms) => {
            Some(Instant::now() + Duration::from_secs_f64(ms / 1e3))
        }
        Some(ms) => {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--budget-ms must be a number of milliseconds >= 0, got {ms}"
            )));
        }
    };
    let result: SampleResult = CompositionSampler::sample(&problem, &config, deadline)
        .map_err(|e| anyhow::anyhow!("bad option: {e}"))
        .bad_input()?;
    if result.stats.overran_deadline {
        eprintln!(
            "jumble sample: overran the {} ms budget by {:.3} ms",
            args.budget_ms.unwrap_or_default(),
            result.stats.overrun_ms
        );
    }
    let output = Output {
        compositions: &result.compositions,
        stats: OutputStats {
            samples: result.stats.samples_drawn,
            sampler: &result.stats,
        },
    };
    let json = serde_json::to_string(&output).context("serialising the result")?;
    match &args.out {
        Some(path) => std::fs::write(path, json + "\n")
            .with_context(|| format!("writing {}", path.display()))?,
        None => {
            let mut stdout = std::io::stdout().lock();
            stdout
                .write_all(json.as_bytes())
                .and_then(|()| stdout.write_all(b"\n"))
                .context("writing to standard output")?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Exit;

    fn args(problem: PathBuf, out: Option<PathBuf>) -> Args {
        Args {
            problem,
            samples: 500,
            ess: 100.0,
            starts: 20,
            t_max: 1 << 16,
            seed: 3,
            budget_ms: None,
            out,
        }
    }

    fn write(name: &str, text: &str) -> PathBuf {
        let path =
            std::env::temp_dir().join(format!("jumble-sample-{}-{name}", std::process::id()));
        std::fs::write(&path, text).expect("write temp file");
        path
    }

    const GOOD: &str = r#"{"n": 4, "p_same": [[0.5, 0.8, 0.1, 0.1], [0.8, 0.5, 0.3, 0.1], [0.1, 0.3, 0.5, 0.6], [0.1, 0.1, 0.6, 0.5]], "edges": [[0, 1], [1, 2], [2, 3]]}"#;

    #[test]
    fn writes_canonical_compositions_and_stats() {
        let problem = write("good.json", GOOD);
        let out =
            std::env::temp_dir().join(format!("jumble-sample-{}-out.json", std::process::id()));
        run(args(problem.clone(), Some(out.clone()))).expect("runs");
        let value: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).expect("output")).expect("json");
        let compositions = value["compositions"].as_array().expect("array");
        assert_eq!(compositions.len(), 500);
        for c in compositions {
            let labels: Vec<u64> = c["labels"]
                .as_array()
                .expect("labels")
                .iter()
                .map(|l| l.as_u64().expect("label"))
                .collect();
            assert_eq!(labels.len(), 4);
            // Canonical: each label is at most one more than the largest before it.
            let mut next = 0;
            for l in labels {
                assert!(l <= next);
                next = next.max(l + 1);
            }
            assert!((c["weight"].as_f64().expect("weight") - 1.0 / 500.0).abs() < 1e-12);
        }
        let stats = &value["stats"];
        assert!(stats["samples"].as_u64().expect("samples") >= 500);
        assert!(stats["min_ess"].as_f64().is_some());
        assert_eq!(stats["coalesced"], serde_json::Value::Bool(true));
        assert!(stats["elapsed_ms"].as_f64().is_some());
        let _ = std::fs::remove_file(problem);
        let _ = std::fs::remove_file(out);
    }

    #[test]
    fn bad_problems_exit_with_code_2() {
        let cases = [
            ("asym", GOOD.replacen("0.8", "0.7", 1)),
            ("range", GOOD.replace("[2, 3]]", "[2, 4]]")),
            ("one", GOOD.replace("0.6", "1.0")),
            (
                "square",
                GOOD.replacen("[0.5, 0.8, 0.1, 0.1]", "[0.5, 0.8, 0.1]", 1),
            ),
            ("dup", GOOD.replace("[2, 3]]", "[2, 3], [1, 0]]")),
            ("self", GOOD.replace("[2, 3]]", "[2, 2]]")),
            ("nan", GOOD.replacen("0.3", "NaN", 1)),
            ("negative", GOOD.replace("[2, 3]]", "[-1, 3]]")),
            ("syntax", "{\"n\": 4,".to_string()),
        ];
        for (name, text) in cases {
            let path = write(&format!("{name}.json"), &text);
            let err = run(args(path.clone(), None)).expect_err(name);
            assert_eq!(err.exit, Exit::BadInput, "{name}");
            assert_eq!(err.exit.code(), 2, "{name}");
            let _ = std::fs::remove_file(path);
        }
        let missing = std::env::temp_dir().join("jumble-sample-does-not-exist.json");
        let err = run(args(missing, None)).expect_err("missing file");
        assert_eq!(err.exit, Exit::BadInput);
    }
}

/// Fuzzing of the problem file (proptest; `JUMBLE_FUZZ_CASES` raises the case count, see the
/// README's "Fuzzing"): valid problems with values replaced, keys deleted or added, rows and
/// edges repeated, and random text. `jumble sample` answers with compositions of the problem's
/// size or refuses the file as bad input (exit 2), and never panics.
#[cfg(test)]
mod fuzz {
    use super::*;
    use crate::error::Exit;
    use crate::fuzz::{edit_json, edits, fuzz_config};
    use proptest::prelude::*;

    /// A valid problem of `n` patches in a chain, probabilities from `p`.
    fn problem(n: usize, p: &[f64]) -> serde_json::Value {
        let mut rows = vec![vec![0.5; n]; n];
        for i in 0..n {
            for j in i + 1..n {
                let v = p[(i * n + j) % p.len()];
                rows[i][j] = v;
                rows[j][i] = v;
            }
        }
        let edges: Vec<[usize; 2]> = (1..n).map(|i| [i - 1, i]).collect();
        serde_json::json!({"n": n, "p_same": rows, "edges": edges})
    }

    fn check(text: &str, seed: u64) -> Result<(), TestCaseError> {
        let dir = tempfile::tempdir().expect("temp dir");
        let (path, out) = (dir.path().join("problem.json"), dir.path().join("out.json"));
        std::fs::write(&path, text).expect("write");
        let args = Args {
            problem: path,
            samples: 20,
            ess: 5.0,
            starts: 4,
            t_max: 512,
            seed,
            budget_ms: Some(20.0),
            out: Some(out.clone()),
        };
        match run(args) {
            Ok(()) => {
                let problem: serde_json::Value = serde_json::from_str(text).expect("it was read");
                let n = problem["n"].as_u64().expect("n") as usize;
                let written: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(&out).expect("output"))
                        .expect("JSON output");
                let compositions = written["compositions"].as_array().expect("compositions");
                prop_assert!(!compositions.is_empty());
                for c in compositions {
                    let labels = c["labels"].as_array().expect("labels");
                    prop_assert_eq!(labels.len(), n);
                    prop_assert!(
                        labels
                            .iter()
                            .all(|l| l.as_u64().is_some_and(|l| l < n as u64))
                    );
                }
            }
            Err(e) => {
                let message = format!("{:#}", e.error);
                prop_assert!(e.exit == Exit::BadInput, "not bad input: {}", message);
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(fuzz_config(150))]

        #[test]
        fn fuzz_problem_file_mutated(
            n in 1usize..7,
            p in proptest::collection::vec(0.01f64..0.99, 1..8),
            edits in edits(3),
            seed in any::<u64>(),
        ) {
            let valid = problem(n, &p);
            let mut value = valid.clone();
            edit_json(&mut value, &edits);
            check(&value.to_string(), seed)?;
            check(&valid.to_string(), seed)?;
        }

        #[test]
        fn fuzz_problem_file_text(
            bytes in proptest::collection::vec(any::<u8>(), 0..120),
            cut in any::<usize>(),
        ) {
            check(&String::from_utf8_lossy(&bytes), 0)?;
            let text = problem(3, &[0.3, 0.6]).to_string();
            check(&text[..cut % (text.len() + 1)], 0)?;
        }
    }
}
