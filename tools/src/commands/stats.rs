//! `jumble stats --input FILE [--json] [--paired]`: the experiments' statistics on any rewards.
//!
//! FILE is JSON Lines, one `{"method": NAME, "reward": NUMBER, ...}` per line (other fields are
//! ignored; blank lines are skipped). Methods are reported in the order they first appear. The
//! definitions are SciPy's and scikit-posthocs' (see the `jumble-stats` crate): per method n,
//! mean, 95 % CI and median; Mann–Whitney U for every pair; with three or more methods
//! Kruskal–Wallis and Conover's post hoc test. `--paired` adds the Wilcoxon signed-rank test per
//! pair and (three or more methods) Friedman's test, pairing the lines by a `scene` field when
//! every line has one, else by their order within each method.
//!
//! `--json` prints one object: `methods`, `mann_whitney`, `kruskal`, `conover` (the last two with
//! three or more methods) and with `--paired` a `paired` object (`scenes`, `wilcoxon`,
//! `friedman`). An undefined p-value (SciPy's NaN) is `null`. Bad input exits 2 naming the file
//! and the line.
use std::path::{Path, PathBuf};

use super::print_stdout;
use crate::error::{BadInput, CliError, CliResult};
use anyhow::{Context, anyhow};
use jumble_stats::{Analysis, Group, Paired, analyze, paired};
use serde::Serialize;
use serde_json::Value;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// JSON Lines file, one {"method": NAME, "reward": NUMBER, ...} per line.
    #[arg(long)]
    input: PathBuf,
    /// Print one JSON object instead of the tables.
    #[arg(long)]
    json: bool,
    /// Also the paired tests (Wilcoxon signed-rank, Friedman): lines paired by their `scene`
    /// field when every line has one, else by their order within each method.
    #[arg(long)]
    paired: bool,
}

/// One line of the input.
#[derive(Debug)]
struct Record {
    line: usize,
    method: String,
    reward: f64,
    /// The `scene` field as JSON text (so `3` and `"3"` are different scenes).
    scene: Option<String>,
}

#[derive(Serialize)]
struct Output<'a> {
    #[serde(flatten)]
    analysis: &'a Analysis,
    #[serde(skip_serializing_if = "Option::is_none")]
    paired: Option<&'a Paired>,
}

pub fn run(args: Args) -> CliResult {
    print_stdout(&render(&args)?)?;
    Ok(())
}

/// The report `run` prints: the JSON object or the tables.
fn render(args: &Args) -> Result<String, CliError> {
    let path = &args.input;
    let records = read_records(path).bad_input()?;
    let groups = groups_in_order(&records);
    if groups.len() < 2 {
        return Err(CliError::bad_input(anyhow!(
            "{}: only one method ({:?}); the tests compare two or more",
            path.display(),
            groups[0].method
        )));
    }
    let analysis = analyze(&groups)
        .map_err(|e| anyhow!("{}: {e}", path.display()))
        .bad_input()?;
    let paired_tests = if args.paired {
        let aligned = paired_groups(path, &records, &groups).bad_input()?;
        Some(
            paired(&aligned)
                .map_err(|e| anyhow!("{}: {e}", path.display()))
                .bad_input()?,
        )
    } else {
        None
    };
    let text = if args.json {
        let output = Output {
            analysis: &analysis,
            paired: paired_tests.as_ref(),
        };
        format!("{}\n", serde_json::to_string_pretty(&output)?)
    } else {
        let mut text = format!(
            "{}: {} lines, {} methods\n\n{}",
            path.display(),
            records.len(),
            groups.len(),
            analysis.to_markdown()
        );
        if let Some(paired_tests) = &paired_tests {
            text.push('\n');
            text.push_str(&paired_tests.to_markdown());
        }
        text
    };
    Ok(text)
}

/// Every non-blank line of `path` as a record; at least one.
fn read_records(path: &Path) -> anyhow::Result<Vec<Record>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut records = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let line_no = index + 1;
        let record = parse_line(line, line_no)
            .with_context(|| format!("{} line {line_no}", path.display()))?;
        records.push(record);
    }
    anyhow::ensure!(
        !records.is_empty(),
        "{}: no records; expected one JSON object {{\"method\": NAME, \"reward\": NUMBER}} per line",
        path.display()
    );
    Ok(records)
}

fn parse_line(line: &str, line_no: usize) -> anyhow::Result<Record> {
    let value: Value = serde_json::from_str(line).map_err(|e| anyhow!("invalid JSON ({e})"))?;
    let Value::Object(fields) = value else {
        anyhow::bail!(
            "expected a JSON object {{\"method\": NAME, \"reward\": NUMBER}}, got {line}"
        );
    };
    let method = match fields.get("method") {
        None => anyhow::bail!("missing \"method\" (the name of the method, a string)"),
        Some(Value::String(name)) => name.clone(),
        Some(other) => anyhow::bail!("\"method\" must be a string, got {other}"),
    };
    let reward = match fields.get("reward") {
        None => anyhow::bail!("missing \"reward\" (a number)"),
        Some(Value::Number(n)) => n
            .as_f64()
            .filter(|r| r.is_finite())
            .ok_or_else(|| anyhow!("\"reward\" {n} is not a finite number"))?,
        Some(other) => anyhow::bail!("\"reward\" must be a number, got {other}"),
    };
    Ok(Record {
        line: line_no,
        method,
        reward,
        scene: fields.get("scene").map(Value::to_string),
    })
}

/// The records grouped by method, methods in order of first appearance, values in file order.
fn groups_in_order(records: &[Record]) -> Vec<Group> {
    let mut groups: Vec<Group> = Vec::new();
    for r in records {
        match groups.iter_mut().find(|g| g.method == r.method) {
            Some(g) => g.values.push(r.reward),
            None => groups.push(Group {
                method: r.method.clone(),
                values: vec![r.reward],
            }),
        }
    }
    groups
}

/// The groups aligned scene by scene: by the `scene` field when every line has one (each
/// method once on every scene, scenes in order of first appearance), else by line order
/// within each method (equal counts).
fn paired_groups(path: &Path, records: &[Record], groups: &[Group]) -> anyhow::Result<Vec<Group>> {
    if !records.iter().all(|r| r.scene.is_some()) {
        let first = &groups[0];
        if let Some(g) = groups.iter().find(|g| g.values.len() != first.values.len()) {
            anyhow::bail!(
                "{}: --paired needs the same number of lines for every method (pairing by \
                 order, as not every line has a \"scene\"): {:?} has {}, {:?} has {}",
                path.display(),
                first.method,
                first.values.len(),
                g.method,
                g.values.len()
            );
        }
        return Ok(groups.to_vec());
    }
    let mut scenes: Vec<&str> = Vec::new();
    for r in records {
        let scene = r.scene.as_deref().expect("every line has a scene");
        if !scenes.contains(&scene) {
            scenes.push(scene);
        }
    }
    let mut aligned = Vec::with_capacity(groups.len());
    for g in groups {
        // (scene index) -> (reward, line) for this method.
        let mut slots: Vec<Option<(f64, usize)>> = vec![None; scenes.len()];
        for r in records.iter().filter(|r| r.method == g.method) {
            let scene = r.scene.as_deref().expect("every line has a scene");
            let k = scenes.iter().position(|s| *s == scene).expect("collected");
            if let Some((_, first_line)) = slots[k] {
                anyhow::bail!(
                    "{} line {}: method {:?} has scene {scene} twice (also on line {first_line})",
                    path.display(),
                    r.line,
                    g.method
                );
            }
            slots[k] = Some((r.reward, r.line));
        }
        let mut values = Vec::with_capacity(scenes.len());
        for (k, slot) in slots.into_iter().enumerate() {
            let Some((reward, _)) = slot else {
                anyhow::bail!(
                    "{}: method {:?} has no line for scene {} (--paired needs every method on \
                     every scene)",
                    path.display(),
                    g.method,
                    scenes[k]
                );
            };
            values.push(reward);
        }
        aligned.push(Group {
            method: g.method.clone(),
            values,
        });
    }
    Ok(aligned)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::parse_args;
    use crate::error::Exit;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().expect("temp file");
        std::io::Write::write_all(&mut f, text.as_bytes()).expect("write");
        f
    }

    fn run_on(text: &str, flags: &[&str]) -> (tempfile::NamedTempFile, Result<String, CliError>) {
        let f = file(text);
        let path = f.path().to_str().expect("utf-8 path").to_owned();
        let mut argv = vec!["stats", "--input", path.as_str()];
        argv.extend_from_slice(flags);
        let result = render(&parse_args::<Args>(&argv));
        (f, result)
    }

    /// The message of a bad-input failure; panics on success or another exit.
    fn bad_input(text: &str, flags: &[&str]) -> String {
        let (f, result) = run_on(text, flags);
        let err = result.expect_err("bad input is refused");
        assert_eq!(err.exit, Exit::BadInput, "{:#}", err.error);
        let message = format!("{:#}", err.error);
        let name = f.path().display().to_string();
        assert!(message.contains(&name), "names the file: {message}");
        message
    }

    const TWO: &str = "{\"method\": \"a\", \"reward\": 3}\n{\"method\": \"b\", \"reward\": 1}\n\
                       {\"method\": \"a\", \"reward\": 5, \"moves\": 4}\n{\"method\": \"b\", \"reward\": 2}\n";

    #[test]
    fn json_has_the_schema_and_paired_adds_its_object() {
        let (_f, result) = run_on(TWO, &["--json"]);
        let json: Value = serde_json::from_str(&result.expect("runs")).expect("one JSON object");
        assert_eq!(json["methods"][0]["method"], "a");
        assert_eq!(json["methods"][0]["n"], 2);
        assert_eq!(json["mann_whitney"][0]["u"], 4.0);
        assert!(json.get("kruskal").is_none() && json.get("paired").is_none());
        let (_f, result) = run_on(TWO, &["--json", "--paired"]);
        let json: Value = serde_json::from_str(&result.expect("runs")).expect("one JSON object");
        assert_eq!(json["paired"]["scenes"], 2);
        assert_eq!(json["paired"]["wilcoxon"][0]["r_plus"], 3.0);
    }

    #[test]
    fn the_tables_name_the_file_and_show_the_paired_tests_when_asked() {
        let (f, result) = run_on(TWO, &["--paired"]);
        let text = result.expect("runs");
        let header = format!("{}: 4 lines, 2 methods", f.path().display());
        assert!(text.starts_with(&header), "{text}");
        assert!(text.contains("| a | b | 4 |"), "{text}");
        assert!(
            text.contains("Wilcoxon signed-rank, paired by scene (2 scenes;"),
            "{text}"
        );
        let (_f, result) = run_on(TWO, &[]);
        assert!(!result.expect("runs").contains("Wilcoxon"));
    }

    #[test]
    fn methods_keep_the_order_of_first_appearance() {
        let f = file(
            "{\"method\": \"z\", \"reward\": 1}\n\n{\"method\": \"a\", \"reward\": 2}\n{\"method\": \"z\", \"reward\": 3.5}\n",
        );
        let records = read_records(f.path()).expect("reads");
        let groups = groups_in_order(&records);
        assert_eq!(groups[0].method, "z");
        assert_eq!(groups[0].values, [1.0, 3.5]);
        assert_eq!(groups[1].method, "a");
        assert_eq!(records[1].line, 3, "blank lines are skipped but counted");
    }

    #[test]
    fn every_kind_of_bad_line_names_its_line() {
        let cases = [
            (
                "{\"method\": \"a\", \"reward\": 1}\n{\"method\": \"b\", \"rew",
                "line 2: invalid JSON",
            ),
            ("{\"method\": \"a\"}\n", "line 1: missing \"reward\""),
            (
                "{\"method\": \"a\", \"reward\": 1}\n{\"method\": \"b\", \"reward\": \"3\"}\n",
                "line 2: \"reward\" must be a number, got \"3\"",
            ),
            ("{\"reward\": 1}\n", "line 1: missing \"method\""),
            (
                "{\"method\": 7, \"reward\": 1}\n",
                "line 1: \"method\" must be a string, got 7",
            ),
            ("[1, 2]\n", "line 1: expected a JSON object"),
        ];
        for (text, expected) in cases {
            let message = bad_input(text, &[]);
            assert!(message.contains(expected), "{expected:?} in {message}");
        }
    }

    #[test]
    fn an_empty_file_one_method_and_an_unreadable_file_are_refused() {
        assert!(bad_input("", &[]).contains("no records"));
        assert!(bad_input("\n  \n", &[]).contains("no records"));
        let one = "{\"method\": \"a\", \"reward\": 1}\n{\"method\": \"a\", \"reward\": 2}\n";
        assert!(bad_input(one, &[]).contains("only one method (\"a\")"));
        let err = render(&parse_args::<Args>(&[
            "stats",
            "--input",
            "/nonexistent/rewards.jsonl",
        ]))
        .expect_err("missing file");
        assert_eq!(err.exit, Exit::BadInput);
        assert!(format!("{:#}", err.error).contains("cannot read /nonexistent/rewards.jsonl"));
    }

    #[test]
    fn unequal_groups_are_refused_only_when_paired() {
        let text = format!("{TWO}{{\"method\": \"a\", \"reward\": 4}}\n");
        run_on(&text, &[])
            .1
            .expect("independent samples may differ in size");
        let message = bad_input(&text, &["--paired"]);
        assert!(message.contains("\"a\" has 3, \"b\" has 2"), "{message}");
    }

    #[test]
    fn scenes_pair_lines_in_any_order_and_must_be_complete() {
        let text = "{\"scene\": 1, \"method\": \"a\", \"reward\": 3}\n\
                    {\"scene\": 0, \"method\": \"b\", \"reward\": 9}\n\
                    {\"scene\": 0, \"method\": \"a\", \"reward\": 8}\n\
                    {\"scene\": 1, \"method\": \"b\", \"reward\": 2}\n";
        let f = file(text);
        let records = read_records(f.path()).expect("reads");
        let groups = groups_in_order(&records);
        let aligned = paired_groups(f.path(), &records, &groups).expect("complete");
        // Scenes in order of first appearance: 1, then 0.
        assert_eq!(aligned[0].values, [3.0, 8.0]);
        assert_eq!(aligned[1].values, [2.0, 9.0]);

        let missing = format!("{text}{{\"scene\": 2, \"method\": \"a\", \"reward\": 1}}\n");
        let message = bad_input(&missing, &["--paired"]);
        assert!(
            message.contains("\"b\" has no line for scene 2"),
            "{message}"
        );
        let twice = format!("{text}{{\"scene\": 0, \"method\": \"b\", \"reward\": 1}}\n");
        let message = bad_input(&twice, &["--paired"]);
        assert!(
            message.contains("line 5: method \"b\" has scene 0 twice (also on line 2)"),
            "{message}"
        );
    }

    #[test]
    fn a_refused_paired_test_is_bad_input() {
        let text = "{\"method\": \"a\", \"reward\": 1}\n{\"method\": \"b\", \"reward\": 1}\n";
        run_on(text, &[]).1.expect("the independent tests run");
        let message = bad_input(text, &["--paired"]);
        assert!(
            message.contains("single scene whose difference is zero"),
            "{message}"
        );
    }
}
