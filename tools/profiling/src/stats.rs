//! Per-stage latency percentiles (HDR histograms) and deadline-miss counts over a run.

use std::cmp::Ordering;
use std::collections::BTreeMap;
use std::fmt;

use hdrhistogram::Histogram;
use serde_json::{Map, Value, json};

use crate::steps::StepRecord;

/// The processes in pipeline order; stages of any other process sort after these,
/// alphabetically.
pub const PIPELINE_ORDER: [&str; 5] = ["sensor", "sampler", "planner", "control", "hardware"];

/// HDR histogram precision: values are recorded in whole microseconds with 3 significant
/// digits, i.e. a reported percentile is within 0.1 % of the true sample value.
pub const SIGNIFICANT_DIGITS: u8 = 3;

/// Latencies above one hour are recorded as one hour (the exact `max` is still kept).
pub const MAX_RECORDED_US: u64 = 3_600_000_000;

/// A `"process.stage"` latency key, ordered by pipeline position of its process, then by stage
/// name with `total` last within its process.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct StageName {
    full: String,
}

impl StageName {
    pub fn new(full: impl Into<String>) -> Self {
        Self { full: full.into() }
    }

    /// The whole key, e.g. `"sampler.mcmc"`.
    pub fn as_str(&self) -> &str {
        &self.full
    }

    /// The part before the first dot (the whole key if it has none).
    pub fn process(&self) -> &str {
        self.full.split_once('.').map_or(&self.full, |(p, _)| p)
    }

    /// The part after the first dot (empty if there is none).
    pub fn stage(&self) -> &str {
        self.full.split_once('.').map_or("", |(_, s)| s)
    }

    fn sort_key(&self) -> (usize, &str, bool, &str) {
        let process = self.process();
        let rank = process_rank(process);
        (rank, process, self.stage() == "total", self.stage())
    }
}

/// Position of a process in [`PIPELINE_ORDER`]; unknown processes share the last rank and are
/// then ordered by name.
pub fn process_rank(process: &str) -> usize {
    PIPELINE_ORDER
        .iter()
        .position(|&known| known == process)
        .unwrap_or(PIPELINE_ORDER.len())
}

/// Orders process names like [`StageName`] orders their stages.
pub fn compare_processes(a: &str, b: &str) -> Ordering {
    (process_rank(a), a).cmp(&(process_rank(b), b))
}

impl Ord for StageName {
    fn cmp(&self, other: &Self) -> Ordering {
        self.sort_key().cmp(&other.sort_key())
    }
}

impl PartialOrd for StageName {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl fmt::Display for StageName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.full)
    }
}

impl serde::Serialize for StageName {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.full)
    }
}

/// Latency statistics of one stage, in milliseconds (µs resolution): percentiles from an HDR
/// histogram (upper bucket edge, clamped to `max`), `max`, `mean` and `count` exact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageStats {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    /// The exact largest sample (not the histogram bucket's upper edge).
    pub max: f64,
    pub mean: f64,
    pub count: u64,
}

/// Statistics of a whole run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LatencySummary {
    /// Stage to its statistics, in pipeline order.
    pub stages: BTreeMap<StageName, StageStats>,
    /// Process (or stage) key of `deadline_missed` to the number of steps it was `true` in.
    /// Keys that were only ever `false` are present with 0.
    pub deadline_misses: BTreeMap<StageName, u64>,
    /// Number of step records summarized.
    pub steps: usize,
    /// Over the steps that follow another grasp of their episode and have every stage: the
    /// time from the previous grasp's end to this one's, and the sum of the step's stages
    /// (`StepRecord::stage_sum_ms`). The two are near when no step waits for anything but work.
    pub grasp_to_grasp: Option<StageStats>,
    pub stage_sum: Option<StageStats>,
}

fn ms_to_us(ms: f64) -> u64 {
    // Inputs are validated finite and non-negative when read; the cast saturates anyway.
    (ms * 1000.0).round() as u64
}

fn us_to_ms(us: u64) -> f64 {
    us as f64 / 1000.0
}

/// One stage's latencies: an HDR histogram in microseconds, the exact max and sum.
pub struct StageAccumulator {
    histogram: Histogram<u64>,
    max_ms: f64,
    sum_ms: f64,
}

impl Default for StageAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

impl StageAccumulator {
    pub fn new() -> Self {
        Self {
            // Fixed bounds keep the memory per stage bounded; `saturating_record` clamps a
            // longer sample to the hour. The bounds and precision are constants that
            // `new_with_bounds` accepts.
            histogram: Histogram::new_with_bounds(1, MAX_RECORDED_US, SIGNIFICANT_DIGITS)
                .expect("constant HDR histogram bounds are valid"),
            max_ms: 0.0,
            sum_ms: 0.0,
        }
    }

    /// Record one latency in milliseconds (a non-finite or negative one as 0).
    pub fn record(&mut self, ms: f64) {
        let sanitized = if ms.is_finite() && ms >= 0.0 { ms } else { 0.0 };
        self.histogram.saturating_record(ms_to_us(sanitized));
        self.max_ms = self.max_ms.max(sanitized);
        self.sum_ms += sanitized;
    }

    /// The percentiles, max, mean and count of what was recorded.
    pub fn finish(&self) -> StageStats {
        let h = &self.histogram;
        // HDR reports the upper edge of a value's bucket, which can lie above the largest
        // sample; a percentile above the max would confuse every reader, so clamp.
        let percentile = |q| us_to_ms(h.value_at_quantile(q)).min(self.max_ms);
        let count = h.len();
        StageStats {
            p50: percentile(0.50),
            p90: percentile(0.90),
            p99: percentile(0.99),
            max: self.max_ms,
            // Exact, unlike the histogram's bucket-midpoint mean.
            mean: if count > 0 {
                self.sum_ms / count as f64
            } else {
                0.0
            },
            count,
        }
    }
}

/// Per-stage percentiles and deadline-miss counts over all records.
pub fn summarize(records: &[StepRecord]) -> LatencySummary {
    let mut accumulators: BTreeMap<StageName, StageAccumulator> = BTreeMap::new();
    let mut deadline_misses: BTreeMap<StageName, u64> = BTreeMap::new();
    for record in records {
        for (stage, &ms) in &record.latency_ms {
            accumulators
                .entry(StageName::new(stage.as_str()))
                .or_default()
                .record(ms);
        }
        for (key, &missed) in &record.deadline_missed {
            *deadline_misses
                .entry(StageName::new(key.as_str()))
                .or_insert(0) += u64::from(missed);
        }
    }
    let (grasp_to_grasp, stage_sum) = step_latency(records);
    LatencySummary {
        stages: accumulators
            .into_iter()
            .map(|(name, acc)| (name, acc.finish()))
            .collect(),
        deadline_misses,
        steps: records.len(),
        grasp_to_grasp,
        stage_sum,
    }
}

/// The grasp-to-grasp times and the stage sums of the same steps.
fn step_latency(records: &[StepRecord]) -> (Option<StageStats>, Option<StageStats>) {
    let mut between = StageAccumulator::new();
    let mut sum = StageAccumulator::new();
    for r in records {
        if let (Some(ms), Some(stages)) = (r.grasp_to_grasp_ms, r.stage_sum_ms()) {
            between.record(ms);
            sum.record(stages);
        }
    }
    if between.histogram.is_empty() {
        return (None, None);
    }
    (Some(between.finish()), Some(sum.finish()))
}

/// Rounds to whole microseconds so JSON output does not carry float noise.
fn ms_json(ms: f64) -> Value {
    json!(round_us(ms))
}

fn misses_json(summary: &LatencySummary) -> Value {
    Value::Object(
        summary
            .deadline_misses
            .iter()
            .map(|(name, &n)| (name.to_string(), json!(n)))
            .collect::<Map<_, _>>(),
    )
}

/// The fragment the launcher merges into `summary.json`:
/// `{"latency_ms": {"<stage>": {"p50", "p99", "max"}}, "deadline_misses": {"<key>": n}}`.
pub fn summary_json(summary: &LatencySummary) -> Value {
    let latency: Map<String, Value> = summary
        .stages
        .iter()
        .map(|(name, s)| {
            (
                name.to_string(),
                json!({"p50": ms_json(s.p50), "p99": ms_json(s.p99), "max": ms_json(s.max)}),
            )
        })
        .collect();
    let step = |s: &Option<StageStats>| {
        s.map(|s| json!({"p50": ms_json(s.p50), "p99": ms_json(s.p99), "max": ms_json(s.max), "count": s.count}))
    };
    json!({
        "latency_ms": latency,
        "deadline_misses": misses_json(summary),
        "grasp_to_grasp_ms": step(&summary.grasp_to_grasp),
        "step_stage_sum_ms": step(&summary.stage_sum),
    })
}

/// One stage in the `--json` report.
#[derive(serde::Serialize)]
struct StageReport {
    count: u64,
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
    mean: f64,
}

/// The `--json` report.
#[derive(serde::Serialize)]
struct Report<'a> {
    steps: usize,
    latency_ms: BTreeMap<&'a StageName, StageReport>,
    deadline_misses: &'a BTreeMap<StageName, u64>,
    /// From the end of one grasp to the end of the next, and the sum of the same steps'
    /// stages; `null` without a step that follows another.
    grasp_to_grasp_ms: Option<StageReport>,
    step_stage_sum_ms: Option<StageReport>,
}

impl From<&StageStats> for StageReport {
    fn from(s: &StageStats) -> Self {
        StageReport {
            count: s.count,
            p50: round_us(s.p50),
            p90: round_us(s.p90),
            p99: round_us(s.p99),
            max: round_us(s.max),
            mean: round_us(s.mean),
        }
    }
}

fn round_us(ms: f64) -> f64 {
    (ms * 1000.0).round() / 1000.0
}

/// The full report printed by `jumble latency --json`: every statistic per stage, as pretty
/// JSON with stages in pipeline order (a `serde_json::Value` would sort them by name).
pub fn report_json(summary: &LatencySummary) -> Result<String, serde_json::Error> {
    let report = Report {
        steps: summary.steps,
        latency_ms: summary
            .stages
            .iter()
            .map(|(name, s)| (name, s.into()))
            .collect(),
        deadline_misses: &summary.deadline_misses,
        grasp_to_grasp_ms: summary.grasp_to_grasp.as_ref().map(Into::into),
        step_stage_sum_ms: summary.stage_sum.as_ref().map(Into::into),
    };
    serde_json::to_string_pretty(&report)
}

/// An aligned text table: stage, count, p50, p90, p99, max (ms), then the deadline misses.
pub fn format_table(summary: &LatencySummary) -> String {
    let header = ["stage", "count", "p50 ms", "p90 ms", "p99 ms", "max ms"];
    let rows: Vec<[String; 6]> = summary
        .stages
        .iter()
        .map(|(name, s)| {
            [
                name.to_string(),
                s.count.to_string(),
                format!("{:.3}", s.p50),
                format!("{:.3}", s.p90),
                format!("{:.3}", s.p99),
                format!("{:.3}", s.max),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (width, cell) in widths.iter_mut().zip(row) {
            *width = (*width).max(cell.len());
        }
    }
    let mut out = String::new();
    let mut push_row = |cells: [&str; 6]| {
        let mut line = format!("{:<w$}", cells[0], w = widths[0]);
        for (cell, width) in cells[1..].iter().zip(&widths[1..]) {
            line.push_str(&format!("  {cell:>width$}"));
        }
        out.push_str(line.trim_end());
        out.push('\n');
    };
    push_row(header);
    for row in &rows {
        push_row([&row[0], &row[1], &row[2], &row[3], &row[4], &row[5]]);
    }
    out.push_str(&format!("\n{} steps\n", summary.steps));
    if let (Some(between), Some(sum)) = (summary.grasp_to_grasp, summary.stage_sum) {
        out.push_str(&format!(
            "grasp to grasp: p50 {:.1} ms, p99 {:.1} ms; the step's stages add up to p50 {:.1} ms ({} steps)\n",
            between.p50, between.p99, sum.p50, between.count
        ));
    }
    if !summary.deadline_misses.is_empty() {
        out.push_str("deadline misses:");
        for (name, n) in &summary.deadline_misses {
            out.push_str(&format!(" {name}={n}"));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sample at rank ceil(q n), the definition HDR histograms implement.
    fn sorted_quantile(sorted: &[f64], q: f64) -> f64 {
        let rank = ((q * sorted.len() as f64).ceil() as usize).max(1);
        sorted[rank - 1]
    }

    fn assert_within_hdr_precision(actual_ms: f64, expected_ms: f64, what: &str) {
        // 3 significant digits: the bucket edge is within 0.1 % above the value, plus the
        // half-microsecond rounding on recording.
        let tolerance = expected_ms * 1e-3 + 0.001;
        assert!(
            (actual_ms - expected_ms).abs() <= tolerance,
            "{what}: hdr {actual_ms} vs exact {expected_ms}"
        );
    }

    #[test]
    fn percentiles_match_a_sorted_vector_within_hdr_precision() {
        // A skewed, deterministic distribution spanning four decades.
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut samples = Vec::new();
        let mut records = Vec::new();
        for i in 0..5000u64 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let unit = (state >> 11) as f64 / (1u64 << 53) as f64;
            let ms = 0.05 * (1.0 + unit * 9.0).powi(4); // 0.05 ms .. 500 ms
            samples.push(ms);
            records.push(StepRecord::for_test(
                i / 100,
                i % 100,
                &[("planner.solver", ms), ("sampler.total", 1.0)],
                &[("planner", i % 10 == 0), ("sampler", false)],
            ));
        }
        let summary = summarize(&records);
        let solver = summary.stages[&StageName::new("planner.solver")];
        samples.sort_by(f64::total_cmp);
        assert_eq!(solver.count, 5000);
        for (q, actual) in [(0.5, solver.p50), (0.9, solver.p90), (0.99, solver.p99)] {
            assert_within_hdr_precision(actual, sorted_quantile(&samples, q), &format!("q{q}"));
        }
        assert_eq!(solver.max, *samples.last().expect("non-empty"));
        let exact_mean = samples.iter().sum::<f64>() / samples.len() as f64;
        assert_within_hdr_precision(solver.mean, exact_mean, "mean");

        assert_eq!(summary.deadline_misses[&StageName::new("planner")], 500);
        assert_eq!(summary.deadline_misses[&StageName::new("sampler")], 0);
        assert_eq!(summary.steps, 5000);
    }

    #[test]
    fn stages_are_in_pipeline_order_with_total_last() {
        let records = [StepRecord::for_test(
            0,
            0,
            &[
                ("zeta.x", 1.0),
                ("ipc.points", 0.05),
                ("hardware.execute", 300.0),
                ("planner.total", 52.0),
                ("planner.grasp_synthesis", 1.2),
                ("sampler.total", 20.5),
                ("sampler.mcmc", 8.2),
                ("sampler.preprocess", 3.0),
                ("sensor.render", 12.1),
                ("control.total", 310.0),
            ],
            &[],
        )];
        let order: Vec<String> = summarize(&records)
            .stages
            .keys()
            .map(ToString::to_string)
            .collect();
        assert_eq!(
            order,
            [
                "sensor.render",
                "sampler.mcmc",
                "sampler.preprocess",
                "sampler.total",
                "planner.grasp_synthesis",
                "planner.total",
                "control.total",
                "hardware.execute",
                "ipc.points",
                "zeta.x",
            ]
        );
    }

    #[test]
    fn summary_json_has_exactly_the_launcher_shape() {
        let records = [
            StepRecord::for_test(0, 0, &[("sampler.total", 20.5)], &[("planner", true)]),
            StepRecord::for_test(0, 1, &[("sampler.total", 10.25)], &[("planner", false)]),
        ];
        let value = summary_json(&summarize(&records));
        let top: Vec<&str> = value
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(top.len(), 4);
        assert!(top.contains(&"latency_ms") && top.contains(&"deadline_misses"));
        // No step followed another with every stage: no step latency.
        assert_eq!(value["grasp_to_grasp_ms"], Value::Null);
        let stage = &value["latency_ms"]["sampler.total"];
        let mut keys: Vec<&str> = stage
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort_unstable();
        assert_eq!(keys, ["max", "p50", "p99"]);
        assert_eq!(stage["max"], json!(20.5));
        // HDR reports the upper edge of the value's bucket: 10.250 ms is in [10.250, 10.255].
        let p50 = stage["p50"].as_f64().expect("number");
        assert!((10.25..=10.256).contains(&p50), "{p50}");
        assert_eq!(value["deadline_misses"]["planner"], json!(1));
    }

    #[test]
    fn grasp_to_grasp_is_set_beside_the_sum_of_the_same_steps_stages() {
        let stages = [
            ("sensor.render", 25.0),
            ("sampler.total", 30.0),
            ("planner.total", 200.0),
            ("control.total", 5.0),
        ];
        let mut first = StepRecord::for_test(0, 0, &stages, &[]);
        first.grasp_to_grasp_ms = None;
        let mut second = StepRecord::for_test(0, 1, &stages, &[]);
        second.grasp_to_grasp_ms = Some(1840.0);
        // A step whose planner stats never arrived has no stage sum and is left out.
        let mut partial = StepRecord::for_test(0, 2, &stages[..2], &[]);
        partial.grasp_to_grasp_ms = Some(9999.0);
        assert_eq!(second.stage_sum_ms(), Some(260.0));
        assert_eq!(partial.stage_sum_ms(), None);
        let summary = summarize(&[first, second, partial]);
        let (between, sum) = (summary.grasp_to_grasp.unwrap(), summary.stage_sum.unwrap());
        assert_eq!((between.count, between.max), (1, 1840.0));
        assert_eq!((sum.count, sum.max), (1, 260.0));
        let value = summary_json(&summary);
        assert_eq!(value["grasp_to_grasp_ms"]["count"], json!(1));
        assert_eq!(value["step_stage_sum_ms"]["max"], json!(260.0));
        assert!(format_table(&summary).contains("grasp to grasp: p50 1840"));
        let report: Value = serde_json::from_str(&report_json(&summary).expect("json")).unwrap();
        assert_eq!(report["grasp_to_grasp_ms"]["max"], json!(1840.0));
        assert_eq!(report["step_stage_sum_ms"]["p50"], json!(260.0));
    }

    #[test]
    fn percentiles_never_exceed_the_exact_max_and_mean_is_exact() {
        let records: Vec<StepRecord> = (0..10)
            .map(|i| StepRecord::for_test(0, i, &[("control.total", 310.0)], &[]))
            .collect();
        let stats = summarize(&records).stages[&StageName::new("control.total")];
        assert_eq!((stats.p50, stats.p90, stats.p99), (310.0, 310.0, 310.0));
        assert_eq!((stats.max, stats.mean, stats.count), (310.0, 310.0, 10));
    }

    #[test]
    fn json_report_lists_stages_in_pipeline_order() {
        let records = [StepRecord::for_test(
            0,
            0,
            &[
                ("planner.total", 2.0),
                ("sensor.render", 1.0),
                ("ipc.points", 0.5),
            ],
            &[("planner", true)],
        )];
        let text = report_json(&summarize(&records)).expect("serializable");
        let sensor = text.find("sensor.render").expect("sensor");
        let planner = text.find("planner.total").expect("planner");
        let ipc = text.find("ipc.points").expect("ipc");
        assert!(sensor < planner && planner < ipc, "{text}");
        let value: Value = serde_json::from_str(&text).expect("valid JSON");
        assert_eq!(value["steps"], json!(1));
        assert_eq!(value["latency_ms"]["planner.total"]["p90"], json!(2.0));
        assert_eq!(value["latency_ms"]["planner.total"]["count"], json!(1));
        assert_eq!(value["deadline_misses"]["planner"], json!(1));
        assert_eq!(value["grasp_to_grasp_ms"], Value::Null);
    }

    #[test]
    fn table_columns_are_aligned() {
        let records = [StepRecord::for_test(
            0,
            0,
            &[("sensor.render", 12.1), ("planner.grasp_synthesis", 1234.5)],
            &[("planner", true)],
        )];
        let table = format_table(&summarize(&records));
        let lines: Vec<&str> = table.lines().take(3).collect();
        assert!(lines[0].starts_with("stage"));
        // Right-aligned numeric columns end at the same character position.
        let ends: Vec<usize> = lines.iter().map(|l| l.len()).collect();
        assert!(ends.iter().all(|&e| e == ends[0]), "{table}");
        assert!(lines[1].starts_with("sensor.render "), "{table}");
        assert!(table.contains("1234.500"));
        assert!(table.contains("deadline misses: planner=1"));
    }
}
