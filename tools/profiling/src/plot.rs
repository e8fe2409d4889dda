//! The Fig. 18-style plot: mean running time per time step, stacked by component.
//!
//! A component is a process. Its time in a step is its `"<process>.total"` stage when the
//! process reports one anywhere in the run (steps without it then contribute nothing), and
//! otherwise the sum of all of its stages in that step. The bar height of a component at step
//! index `k` is the mean over all episodes' step `k` records in which the component appears.
//!
//! The components are stacked as reported; a process whose total includes a call into another
//! process (control waiting for the hardware) is not deduplicated, because nesting cannot be
//! known from the keys alone.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use plotters::prelude::*;

use crate::stats::{StageName, compare_processes};
use crate::steps::{ReportError, StepRecord};

/// One stacked component of the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotComponent {
    pub process: String,
    /// Legend text: `"sampler.total"`, or the summed stage keys joined by `+`.
    pub label: String,
    /// Mean milliseconds per step index; `None` where no record of that step had the component.
    pub mean_ms_per_step: Vec<Option<f64>>,
}

/// Mean per-step time of every process, in pipeline order, over step indices `0..=max step`.
pub fn step_components(records: &[StepRecord]) -> Vec<PlotComponent> {
    let Some(max_step) = records.iter().map(|r| r.step).max() else {
        return Vec::new();
    };
    // Step indices are untrusted; cap the plotted range so a corrupt index cannot make us
    // allocate without bound.
    let step_count = usize::try_from(max_step).map_or(MAX_PLOTTED_STEPS, |m| {
        m.saturating_add(1).min(MAX_PLOTTED_STEPS)
    });

    let mut stages_by_process: BTreeMap<String, BTreeSet<StageName>> = BTreeMap::new();
    for record in records {
        for stage in record.latency_ms.keys() {
            let name = StageName::new(stage.as_str());
            stages_by_process
                .entry(name.process().to_owned())
                .or_default()
                .insert(name);
        }
    }
    let mut processes: Vec<&String> = stages_by_process.keys().collect();
    processes.sort_by(|a, b| compare_processes(a, b));

    processes
        .into_iter()
        .map(|process| {
            let total_key = format!("{process}.total");
            let stages = &stages_by_process[process];
            let uses_total = stages.iter().any(|s| s.as_str() == total_key);
            let label = if uses_total {
                total_key.clone()
            } else {
                stages
                    .iter()
                    .map(StageName::as_str)
                    .collect::<Vec<_>>()
                    .join("+")
            };
            let mut sums = vec![(0.0f64, 0u64); step_count];
            for record in records {
                let Some(slot) = usize::try_from(record.step)
                    .ok()
                    .and_then(|step| sums.get_mut(step))
                else {
                    continue;
                };
                let value = if uses_total {
                    record.latency_ms.get(&total_key).copied()
                } else {
                    let mut parts = record
                        .latency_ms
                        .iter()
                        .filter(|(k, _)| StageName::new(k.as_str()).process() == process)
                        .map(|(_, &v)| v)
                        .peekable();
                    parts.peek().is_some().then(|| parts.sum())
                };
                if let Some(ms) = value {
                    slot.0 += ms;
                    slot.1 += 1;
                }
            }
            PlotComponent {
                process: process.clone(),
                label,
                mean_ms_per_step: sums
                    .into_iter()
                    .map(|(sum, n)| (n > 0).then(|| sum / n as f64))
                    .collect(),
            }
        })
        .collect()
}

const WIDTH_PX: u32 = 960;
const HEIGHT_PX: u32 = 540;
/// The chart's plotting area height: the image minus caption, margins and x labels.
const PLOT_HEIGHT_PX: f64 = 410.0;
const LEGEND_ROW_PX: f64 = 19.0;

/// The plot shows at most this many step indices.
pub const MAX_PLOTTED_STEPS: usize = 1000;

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// The `index`-th colour of jumble's plots (cycling through eight).
pub fn colour(index: usize) -> RGBColor {
    COLOURS[index % COLOURS.len()]
}

/// Draws the stacked per-step plot as SVG to `path`.
pub fn write_latency_svg(path: &Path, records: &[StepRecord]) -> Result<(), ReportError> {
    let plot_error = |message: String| ReportError::Plot {
        path: path.to_owned(),
        message,
    };
    let components = step_components(records);
    let step_count = components.first().map_or(0, |c| c.mean_ms_per_step.len());
    if step_count == 0 {
        return Err(plot_error(
            "no latency measurements in the steps".to_owned(),
        ));
    }
    let episodes = records
        .iter()
        .map(|r| r.episode)
        .collect::<BTreeSet<_>>()
        .len();
    let stacked_max = (0..step_count)
        .map(|k| {
            components
                .iter()
                .filter_map(|c| c.mean_ms_per_step[k])
                .sum::<f64>()
        })
        .fold(0.0f64, f64::max);
    // Leave headroom above the tallest stack for the legend in the upper right corner, so it
    // never hides a bar: about LEGEND_ROW_PX per entry of a plot area about PLOT_HEIGHT_PX tall.
    let legend_px = LEGEND_ROW_PX * components.len() as f64 + 30.0;
    let bar_fraction = (1.0 - legend_px / PLOT_HEIGHT_PX).max(0.3);
    let y_max = if stacked_max > 0.0 {
        stacked_max / bar_fraction
    } else {
        1.0
    };

    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = SVGBackend::new(path, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("Mean running time per time step ({episodes} episodes)"),
                ("sans-serif", 24),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5f64..(step_count as f64 - 0.5), 0.0f64..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .x_desc("time step")
            .y_desc("mean running time (ms)")
            .x_labels(step_count.min(20))
            .x_label_formatter(&|x| {
                let rounded = x.round();
                if (x - rounded).abs() < 1e-6 && rounded >= 0.0 {
                    format!("{rounded:.0}")
                } else {
                    String::new()
                }
            })
            .draw()?;

        let mut base = vec![0.0f64; step_count];
        for (index, component) in components.iter().enumerate() {
            let colour = colour(index);
            let mut bars = Vec::new();
            for (k, mean) in component.mean_ms_per_step.iter().enumerate() {
                if let Some(ms) = mean {
                    let x = k as f64;
                    bars.push(Rectangle::new(
                        [(x - 0.35, base[k]), (x + 0.35, base[k] + ms)],
                        colour.filled(),
                    ));
                    base[k] += ms;
                }
            }
            chart
                .draw_series(bars)?
                .label(component.label.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled())
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|err| plot_error(err.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(episode: u64, step: u64, latencies: &[(&str, f64)]) -> StepRecord {
        StepRecord::for_test(episode, step, latencies, &[])
    }

    fn synthetic_run() -> Vec<StepRecord> {
        let mut records = Vec::new();
        for episode in 0..3 {
            for step in 0..4 {
                let t = (episode * 4 + step) as f64;
                records.push(record(
                    episode,
                    step,
                    &[
                        ("sensor.render", 12.0),
                        ("sampler.preprocess", 3.0),
                        ("sampler.mcmc", 8.0 + t),
                        ("sampler.total", 20.0 + t),
                        ("planner.solver", 50.0),
                        ("planner.total", 52.0),
                        ("hardware.execute", 300.0),
                        ("ipc.points", 0.05),
                        ("ipc.belief", 0.15),
                    ],
                ));
            }
        }
        records
    }

    #[test]
    fn components_use_totals_or_stage_sums_in_pipeline_order() {
        let components = step_components(&synthetic_run());
        let labels: Vec<&str> = components.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "sensor.render",
                "sampler.total",
                "planner.total",
                "hardware.execute",
                "ipc.belief+ipc.points"
            ]
        );
        // sampler.total at step 1 over episodes 0..3: 20 + {1, 5, 9} -> mean 25.
        assert_eq!(components[1].mean_ms_per_step[1], Some(25.0));
        let ipc = components[4].mean_ms_per_step[0].expect("ipc measured");
        assert!((ipc - 0.2).abs() < 1e-12);
    }

    #[test]
    fn steps_missing_a_component_leave_a_gap() {
        let records = [
            record(0, 0, &[("sampler.total", 1.0)]),
            record(0, 2, &[("sampler.total", 3.0), ("planner.total", 2.0)]),
        ];
        let components = step_components(&records);
        assert_eq!(components[0].mean_ms_per_step, [Some(1.0), None, Some(3.0)]);
        assert_eq!(components[1].mean_ms_per_step, [None, None, Some(2.0)]);
    }

    #[test]
    fn svg_is_written_with_legend_and_axis_labels() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("latency.svg");
        write_latency_svg(&path, &synthetic_run()).expect("plot");
        let svg = std::fs::read_to_string(&path).expect("svg written");
        assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(200)]);
        for text in [
            "sensor.render",
            "sampler.total",
            "planner.total",
            "hardware.execute",
            "ipc.belief+ipc.points",
            "time step",
            "mean running time (ms)",
            "3 episodes",
        ] {
            assert!(svg.contains(text), "svg lacks {text:?}");
        }
        // 5 components x 4 steps bars, plus legend swatches.
        assert!(svg.matches("<rect").count() >= 20);
    }

    #[test]
    fn empty_latencies_are_a_plot_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("latency.svg");
        let err = write_latency_svg(&path, &[record(0, 0, &[])]).expect_err("nothing to plot");
        assert!(matches!(err, ReportError::Plot { .. }));
    }
}
