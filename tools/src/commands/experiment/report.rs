//! `jumble experiment report DIR...`: merges experiment directories (the shards of one
//! experiment, or one directory), and writes the statistics, the plots and `report.md`.

use super::plan::{Manifest, Shard};
use super::plots::{self, Bar, COMPONENTS, RunningTime, component_ms};
use super::results::{self, ResultLine, Tail};
use crate::error::{BadInput, CliError, CliResult};
use jumble_profiling::steps::stage_sum_ms;
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Experiment directories: one, or the shards of one experiment.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where report.md, report.json and the plots go (default: DIR/report of the first).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> CliResult {
    let merged = Merged::load(&args.dirs)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.dirs[0].join("report"));
    std::fs::create_dir_all(&out).map_err(|e| anyhow::anyhow!("create {}: {e}", out.display()))?;
    let report = Report::compute(&merged)?;
    report.draw(&out, &Report::title(&merged))?;
    let markdown = report.markdown(&merged);
    let json = report.json(&merged);
    jumble_types::fs::write_atomically(&out.join("report.md"), markdown.as_bytes())
        .map_err(|e| anyhow::anyhow!("write report.md: {e}"))?;
    let json_text = serde_json::to_string_pretty(&json)?;
    jumble_types::fs::write_atomically(&out.join("report.json"), json_text.as_bytes())
        .map_err(|e| anyhow::anyhow!("write report.json: {e}"))?;
    if args.json {
        crate::commands::print_stdout(&format!("{json_text}\n"))?;
    } else {
        crate::commands::print_stdout(&format!("{markdown}\nwritten to {}\n", out.display()))?;
    }
    Ok(())
}

/// The results of one experiment, from every directory given.
pub struct Merged {
    pub manifests: Vec<Manifest>,
    /// The methods in the order the experiment names them.
    pub methods: Vec<String>,
    pub lines: Vec<ResultLine>,
    /// Shards of the split that no directory given holds.
    pub missing_shards: Vec<Shard>,
}

impl Merged {
    pub fn load(dirs: &[PathBuf]) -> Result<Merged, CliError> {
        let mut manifests: Vec<Manifest> = Vec::new();
        let mut lines: Vec<ResultLine> = Vec::new();
        let mut seen = BTreeSet::new();
        for dir in dirs {
            let manifest = Manifest::read(&dir.join("manifest.json")).bad_input()?;
            if let Some(first) = manifests.first() {
                if let Some(why) = first.incompatibility(&manifest) {
                    return Err(CliError::bad_input(anyhow::anyhow!(
                        "{} is not part of the experiment in {}: {why}",
                        dir.display(),
                        dirs[0].display()
                    )));
                }
                crate::ensure_input!(
                    first.shard.count == manifest.shard.count,
                    "{} is shard {} but {} is shard {}: shards of different splits",
                    dir.display(),
                    manifest.shard,
                    dirs[0].display(),
                    first.shard
                );
                crate::ensure_input!(
                    manifests.iter().all(|m| m.shard != manifest.shard),
                    "shard {} is given twice ({})",
                    manifest.shard,
                    dir.display()
                );
            }
            let existing = results::read(&dir.join("results.jsonl"), Tail::Leave)?;
            if let Some(message) = existing.recovered {
                eprintln!("jumble: {message} (left in place: it may be an experiment writing)");
            }
            for line in existing.lines {
                crate::ensure_input!(
                    seen.insert((line.scene, line.method.clone())),
                    "scene {} with {} is in more than one directory ({})",
                    line.scene,
                    line.method,
                    dir.display()
                );
                lines.push(line);
            }
            manifests.push(manifest);
        }
        let mut methods: Vec<String> = Vec::new();
        for m in manifests.iter().flat_map(|m| m.methods.iter()) {
            if !methods.contains(m) {
                methods.push(m.clone());
            }
        }
        let count = manifests[0].shard.count;
        let missing_shards = (0..count)
            .map(|index| Shard { index, count })
            .filter(|s| manifests.iter().all(|m| m.shard != *s))
            .collect();
        lines.sort_by(|a, b| (a.scene, &a.method).cmp(&(b.scene, &b.method)));
        Ok(Merged {
            manifests,
            methods,
            lines,
            missing_shards,
        })
    }

    fn of<'a>(&'a self, method: &'a str) -> impl Iterator<Item = &'a ResultLine> + 'a {
        self.lines.iter().filter(move |l| l.method == method)
    }
}

/// What the report says of one method beyond its rewards.
struct MethodFacts {
    method: String,
    rewards: Vec<f64>,
    summary: jumble_stats::Summary,
    moves: f64,
    success_rate: Option<f64>,
    moved_aside: f64,
    wrong_boxed: f64,
    /// Over the episodes where it was measured: grasps that lifted a non-red object and
    /// revealed a fully red one (the paper's "occluders removed to reveal a red object").
    revealed_red: Option<u64>,
    stop_reasons: BTreeMap<String, usize>,
    /// Of the episodes whose end was measured, the share the planner stopped while the arm
    /// could still lift an object, and how many were measured.
    stopped_early: Option<(f64, usize)>,
    restarts: u64,
    deadline_misses: u64,
    wall_s: f64,
    grasp_to_grasp: Option<[f64; 2]>,
    stage_sum_p50: Option<f64>,
    running_time: RunningTime,
}

pub struct Report {
    facts: Vec<MethodFacts>,
    analysis: Result<jumble_stats::Analysis, String>,
    paired: Result<jumble_stats::Paired, String>,
}

/// The `q` quantile of `values` by nearest rank (what a reader computes by hand).
fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    Some(values[rank - 1])
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn method_facts(merged: &Merged, method: &str) -> MethodFacts {
    let lines: Vec<&ResultLine> = merged.of(method).collect();
    let rewards: Vec<f64> = lines.iter().map(|l| l.reward).collect();
    // The counts come from a file: summed in u64 (saturating), so that no file overflows them.
    let total = |values: &mut dyn Iterator<Item = u64>| values.fold(0u64, u64::saturating_add);
    let grasps = total(&mut lines.iter().map(|l| u64::from(l.grasps)));
    let succeeded = total(&mut lines.iter().map(|l| u64::from(l.grasps_succeeded)));
    let mut stop_reasons = BTreeMap::new();
    for l in &lines {
        *stop_reasons.entry(l.stop_reason.clone()).or_insert(0) += 1;
    }
    let mut between = Vec::new();
    let mut sums = Vec::new();
    for l in &lines {
        for (step, g2g) in l.steps.iter().zip(&l.steps_grasp_to_grasp_ms) {
            if let (Some(g), Some(s)) = (g2g, stage_sum_ms(step)) {
                between.push(*g);
                sums.push(s);
            }
        }
    }
    let early: Vec<bool> = lines.iter().filter_map(|l| l.stopped_early()).collect();
    let stopped_early = (!early.is_empty()).then(|| {
        let n = early.iter().filter(|&&e| e).count();
        (n as f64 / early.len() as f64, early.len())
    });
    let steps = lines.iter().map(|l| l.steps.len()).max().unwrap_or(0);
    let components = COMPONENTS
        .iter()
        .map(|(name, stages)| {
            let per_step = (0..steps)
                .map(|k| {
                    let v: Vec<f64> = lines
                        .iter()
                        .filter_map(|l| l.steps.get(k).and_then(|s| component_ms(s, stages)))
                        .collect();
                    (!v.is_empty()).then(|| mean(v.into_iter()))
                })
                .collect();
            (name.to_string(), per_step)
        })
        .collect();
    MethodFacts {
        method: method.to_string(),
        summary: jumble_stats::describe(&rewards),
        rewards,
        moves: mean(lines.iter().map(|l| f64::from(l.moves))),
        success_rate: (grasps > 0).then(|| succeeded as f64 / grasps as f64),
        moved_aside: mean(lines.iter().map(|l| f64::from(l.moved_aside))),
        wrong_boxed: mean(lines.iter().map(|l| f64::from(l.wrong_boxed))),
        revealed_red: lines
            .iter()
            .filter_map(|l| l.revealed_red.map(u64::from))
            .reduce(u64::saturating_add),
        stop_reasons,
        stopped_early,
        restarts: total(&mut lines.iter().map(|l| u64::from(l.restarts))),
        deadline_misses: total(
            &mut lines
                .iter()
                .flat_map(|l| l.deadline_misses.values().copied()),
        ),
        wall_s: lines.iter().map(|l| l.wall_s).sum(),
        grasp_to_grasp: quantile(&mut between, 0.5)
            .zip(quantile(&mut between, 0.99))
            .map(|(a, b)| [a, b]),
        stage_sum_p50: quantile(&mut sums, 0.5),
        running_time: RunningTime {
            method: method.to_string(),
            components,
        },
    }
}

impl Report {
    pub fn compute(merged: &Merged) -> Result<Report, CliError> {
        crate::ensure_input!(
            !merged.lines.is_empty(),
            "no finished episodes in {}",
            merged
                .manifests
                .iter()
                .map(|m| m.command.join(" "))
                .collect::<Vec<_>>()
                .join("; ")
        );
        let methods: Vec<&String> = merged
            .methods
            .iter()
            .filter(|m| merged.of(m).next().is_some())
            .collect();
        let groups: Vec<jumble_stats::Group> = methods
            .iter()
            .map(|m| jumble_stats::Group {
                method: m.to_string(),
                values: merged.of(m).map(|l| l.reward).collect(),
            })
            .collect();
        // The scenes every method finished, in order: the paired tests' rows.
        let common: BTreeSet<u32> = methods
            .iter()
            .map(|m| merged.of(m).map(|l| l.scene).collect::<BTreeSet<u32>>())
            .reduce(|a, b| a.intersection(&b).copied().collect())
            .unwrap_or_default();
        let paired_groups: Vec<jumble_stats::Group> = methods
            .iter()
            .map(|m| jumble_stats::Group {
                method: m.to_string(),
                values: merged
                    .of(m)
                    .filter(|l| common.contains(&l.scene))
                    .map(|l| l.reward)
                    .collect(),
            })
            .collect();
        Ok(Report {
            facts: methods.iter().map(|m| method_facts(merged, m)).collect(),
            analysis: jumble_stats::analyze(&groups).map_err(|e| e.to_string()),
            paired: jumble_stats::paired(&paired_groups).map_err(|e| e.to_string()),
        })
    }

    fn title(merged: &Merged) -> String {
        let m = &merged.manifests[0];
        let world = match m.world.as_str() {
            "physics" => String::new(),
            other => format!(", {other} world"),
        };
        format!("{}, {} perception{world}", m.task, m.perception)
    }

    /// The plots, titled with `title` (the task, perception and world).
    pub fn draw(&self, out: &Path, title: &str) -> anyhow::Result<()> {
        let bars: Vec<Bar> = self
            .facts
            .iter()
            .map(|f| Bar {
                method: f.method.clone(),
                mean: f.summary.mean,
                ci95: f.summary.ci95,
            })
            .collect();
        let reward_title = format!("{title}: mean reward per scene");
        plots::reward_bars(&out.join("reward.svg"), &reward_title, &bars)?;
        let rewards: Vec<(String, Vec<f64>)> = self
            .facts
            .iter()
            .map(|f| (f.method.clone(), f.rewards.clone()))
            .collect();
        let distribution_title = format!("{title}: rewards");
        let distribution = out.join("reward_distribution.svg");
        plots::reward_distribution(&distribution, &distribution_title, &rewards)?;
        let times: Vec<RunningTime> = self.facts.iter().map(|f| f.running_time.clone()).collect();
        let time_title = format!("{title}: mean running time per component and time step");
        plots::running_time(&out.join("running_time.svg"), &time_title, &times)
    }

    pub fn json(&self, merged: &Merged) -> Value {
        let methods: Vec<Value> = self
            .facts
            .iter()
            .map(|f| {
                json!({
                    "method": f.method,
                    "n": f.summary.n,
                    "mean": f.summary.mean,
                    "ci95": f.summary.ci95,
                    "median": f.summary.median,
                    "moves": f.moves,
                    "grasp_success_rate": f.success_rate,
                    "moved_aside": f.moved_aside,
                    "wrong_boxed": f.wrong_boxed,
                    "revealed_red": f.revealed_red,
                    "stop_reasons": f.stop_reasons,
                    "stopped_early": f.stopped_early.map(|(share, measured)| json!({"share": share, "measured": measured})),
                    "restarts": f.restarts,
                    "deadline_misses": f.deadline_misses,
                    "wall_s": f.wall_s,
                    "grasp_to_grasp_ms": f.grasp_to_grasp.map(|[p50, p99]| json!({"p50": p50, "p99": p99})),
                    "step_stage_sum_ms_p50": f.stage_sum_p50,
                })
            })
            .collect();
        let or_error = |r: Result<Value, String>| r.unwrap_or_else(|e| json!({"error": e}));
        json!({
            "experiment": {
                "task": merged.manifests[0].task,
                "perception": merged.manifests[0].perception,
                "world": merged.manifests[0].world,
                "seed": merged.manifests[0].seed,
                "git_revision": merged.manifests[0].git_revision,
                "config_sha256": merged.manifests[0].config.sha256,
                "shards": merged.manifests.iter().map(|m| m.shard.to_string()).collect::<Vec<_>>(),
                "missing_shards": merged.missing_shards.iter().map(ToString::to_string).collect::<Vec<_>>(),
            },
            "methods": methods,
            "tests": or_error(self.analysis.as_ref().map_err(Clone::clone).and_then(|a| serde_json::to_value(a).map_err(|e| e.to_string()))),
            "paired": or_error(self.paired.as_ref().map_err(Clone::clone).and_then(|p| serde_json::to_value(p).map_err(|e| e.to_string()))),
        })
    }

    pub fn markdown(&self, merged: &Merged) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# Experiment report: {}\n", Self::title(merged));
        self.write_provenance(&mut md, merged);
        self.write_rewards(&mut md);
        let _ = writeln!(md, "## Tests on independent samples (as the paper)\n");
        match &self.analysis {
            Ok(a) => md.push_str(&a.tests_markdown()),
            Err(e) => {
                let _ = writeln!(md, "No tests: {e}.");
            }
        }
        let _ = writeln!(md, "\n## Paired tests (every method on the same scenes)\n");
        match &self.paired {
            Ok(p) => md.push_str(&p.to_markdown()),
            Err(e) => {
                let _ = writeln!(md, "No paired tests: {e}.");
            }
        }
        self.write_running_time(&mut md);
        md
    }

    fn write_provenance(&self, md: &mut String, merged: &Merged) {
        let m = &merged.manifests[0];
        let _ = writeln!(md, "Made by:\n");
        let _ = writeln!(md, "```");
        for manifest in &merged.manifests {
            let _ = writeln!(md, "{}", shell_words(&manifest.command));
        }
        let _ = writeln!(md, "{}", shell_words(&std::env::args().collect::<Vec<_>>()));
        let _ = writeln!(md, "```\n");
        let _ = writeln!(
            md,
            "Code {}, configuration sha256 {}, scene seeds {} * 1000003 + k.",
            m.git_revision, m.config.sha256, m.seed
        );
        for (name, pinned) in &m.models {
            let _ = writeln!(
                md,
                "Model {name}: {} (sha256 {}).",
                pinned.path, pinned.sha256
            );
        }
        if !merged.missing_shards.is_empty() {
            let missing: Vec<String> = merged
                .missing_shards
                .iter()
                .map(ToString::to_string)
                .collect();
            let _ = writeln!(
                md,
                "\n**Incomplete:** shards {} are not included.",
                missing.join(", ")
            );
        }
        md.push('\n');
    }

    fn write_rewards(&self, md: &mut String) {
        let _ = writeln!(md, "## Reward per method\n");
        let _ = writeln!(
            md,
            "| method | n | mean | 95 % CI | median | grasp success | moves | moved aside | wrong box | revealed red | stopped early | wall (s) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
        for f in &self.facts {
            let s = &f.summary;
            let _ = writeln!(
                md,
                "| {} | {} | {:.3} | [{:.3}, {:.3}] | {} | {} | {:.2} | {:.2} | {:.2} | {} | {} | {:.0} |",
                f.method,
                s.n,
                s.mean,
                s.ci95[0],
                s.ci95[1],
                s.median,
                f.success_rate
                    .map_or("-".into(), |r| format!("{:.0} %", r * 100.0)),
                f.moves,
                f.moved_aside,
                f.wrong_boxed,
                f.revealed_red.map_or("-".into(), |n| n.to_string()),
                f.stopped_early
                    .map_or("-".into(), |(share, _)| format!("{:.0} %", share * 100.0)),
                f.wall_s
            );
        }
        let _ = writeln!(
            md,
            "\n*Stopped early*: the planner stopped while the simulated arm could still have \
             lifted an object from the table (ground truth: some top-down grasp of the arm on \
             it, tried on the world as it was at the stop), as a share of the episodes where \
             that was measured. *Revealed red*: over all episodes, the grasps that lifted a \
             non-red object and left a fully red one at least {:.0} % of its image less hidden \
             (ground truth; the paper's \"occluders removed to reveal a red object\"). *Moved \
             aside* and *wrong box* are per episode.",
            jumble_sim::REVEAL_MIN_GAIN * 100.0
        );
        let _ = writeln!(
            md,
            "\n![mean reward with 95 % confidence intervals](reward.svg)\n"
        );
        let _ = writeln!(
            md,
            "![share of scenes at each reward](reward_distribution.svg)\n"
        );
    }

    fn write_running_time(&self, md: &mut String) {
        let _ = writeln!(md, "\n## Running time\n");
        let _ = writeln!(
            md,
            "| method | grasp to grasp p50 (ms) | p99 (ms) | the step's stages p50 (ms) | restarts | deadline misses | stop reasons |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|");
        for f in &self.facts {
            let (p50, p99) = f.grasp_to_grasp.map_or(("-".into(), "-".into()), |[a, b]| {
                (format!("{a:.0}"), format!("{b:.0}"))
            });
            let reasons: Vec<String> = f
                .stop_reasons
                .iter()
                .map(|(r, n)| format!("{r}: {n}"))
                .collect();
            let _ = writeln!(
                md,
                "| {} | {p50} | {p99} | {} | {} | {} | {} |",
                f.method,
                f.stage_sum_p50.map_or("-".into(), |v| format!("{v:.0}")),
                f.restarts,
                f.deadline_misses,
                reasons.join(", ")
            );
        }
        let _ = writeln!(
            md,
            "\n![mean running time per component and time step (Fig. 18)](running_time.svg)"
        );
    }
}

/// A command line as a shell would take it back.
fn shell_words(words: &[String]) -> String {
    words
        .iter()
        .map(|w| {
            if !w.is_empty()
                && w.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./,=:".contains(c))
            {
                w.clone()
            } else {
                format!("'{}'", w.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}
