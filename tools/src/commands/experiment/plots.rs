//! The report's pictures, as SVG: the mean reward per method with its 95 % confidence
//! interval (the paper's Figs. 12 and 15), the distribution of the rewards per method, and the
//! running time per component, method and time step (Fig. 18).

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// One bar per method: mean and 95 % confidence interval.
pub struct Bar {
    pub method: String,
    pub mean: f64,
    pub ci95: [f64; 2],
}

/// The palette of jumble's plots (`jumble_profiling::plot`), so a method's colour reads alike.
use jumble_profiling::plot::colour;

fn plot_error(path: &Path, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("draw {}: {e:?}", path.display())
}

/// A value range that holds `values` and zero, with a little room.
fn range_with_zero(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let pad = ((hi - lo) * 0.1).max(0.5);
    (if lo < 0.0 { lo - pad } else { 0.0 }, hi + pad)
}

/// Mean reward per method with 95 % confidence intervals.
pub fn reward_bars(path: &Path, title: &str, bars: &[Bar]) -> anyhow::Result<()> {
    let n = bars.len();
    let (lo, hi) = range_with_zero(bars.iter().flat_map(|b| [b.mean, b.ci95[0], b.ci95[1]]));
    let root = SVGBackend::new(path, (160 * n as u32 + 160, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let names: Vec<String> = bars.iter().map(|b| b.method.clone()).collect();
    let axes = Axes {
        title,
        categories: &names,
        x_desc: None,
        y_desc: "mean reward per scene (95 % CI)",
        y: lo..hi,
    };
    let mut chart = axes.chart(&root, path)?;
    chart
        .draw_series(bars.iter().enumerate().map(|(i, b)| {
            let x = i as f64;
            Rectangle::new([(x - 0.3, 0.0), (x + 0.3, b.mean)], colour(i).filled())
        }))
        .map_err(|e| plot_error(path, e))?;
    for (i, b) in bars.iter().enumerate() {
        let x = i as f64;
        let [l, h] = b.ci95;
        let whisker = [
            vec![(x, l), (x, h)],
            vec![(x - 0.1, l), (x + 0.1, l)],
            vec![(x - 0.1, h), (x + 0.1, h)],
        ];
        chart
            .draw_series(
                whisker
                    .into_iter()
                    .map(|p| PathElement::new(p, BLACK.stroke_width(2))),
            )
            .map_err(|e| plot_error(path, e))?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// The share of scenes at each reward value, per method (grouped bars).
pub fn reward_distribution(
    path: &Path,
    title: &str,
    rewards: &[(String, Vec<f64>)],
) -> anyhow::Result<()> {
    let mut values: Vec<f64> = rewards
        .iter()
        .flat_map(|(_, r)| r.iter().copied())
        .collect();
    values.sort_by(f64::total_cmp);
    values.dedup();
    let k = values.len().max(1);
    let m = rewards.len().max(1);
    let share =
        |r: &[f64], v: f64| r.iter().filter(|&&x| x == v).count() as f64 / r.len().max(1) as f64;
    let top = rewards
        .iter()
        .flat_map(|(_, r)| values.iter().map(move |&v| share(r, v)))
        .fold(0.0f64, f64::max);
    let width = ((24 * k * m) as u32 + 320).min(1400);
    let root = SVGBackend::new(path, (width, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let labels: Vec<String> = values.iter().map(|v| format!("{v}")).collect();
    let axes = Axes {
        title,
        categories: &labels,
        x_desc: Some("reward of a scene"),
        y_desc: "share of scenes",
        y: 0.0..(top * 1.15).max(0.1),
    };
    let mut chart = axes.chart(&root, path)?;
    let width = 0.8 / m as f64;
    for (j, (method, r)) in rewards.iter().enumerate() {
        let c = colour(j);
        let bars = values.iter().enumerate().map(|(i, &v)| {
            let x0 = i as f64 - 0.4 + j as f64 * width;
            Rectangle::new([(x0, 0.0), (x0 + width * 0.9, share(r, v))], c.filled())
        });
        labelled_bars(&mut chart, bars, method, c, path)?;
    }
    draw_legend(&mut chart, path)?;
    root.present().map_err(|e| plot_error(path, e))
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The axes of a bar chart over categories (methods, reward values): category i is centred on
/// x = i and labelled there.
struct Axes<'a> {
    title: &'a str,
    categories: &'a [String],
    x_desc: Option<&'a str>,
    y_desc: &'a str,
    y: std::ops::Range<f64>,
}

impl Axes<'_> {
    fn chart<'a, 'b>(
        &self,
        root: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
        path: &Path,
    ) -> anyhow::Result<Chart<'a, 'b>> {
        let n = self.categories.len();
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, self.y.clone())
            .map_err(|e| plot_error(path, e))?;
        let label = |x: &f64| {
            let i = x.round();
            match self.categories.get(i as usize) {
                Some(name) if (x - i).abs() < 1e-6 && i >= 0.0 => name.clone(),
                _ => String::new(),
            }
        };
        let mut mesh = chart.configure_mesh();
        mesh.disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&label)
            .y_desc(self.y_desc);
        if let Some(x_desc) = self.x_desc {
            mesh.x_desc(x_desc);
        }
        mesh.draw().map_err(|e| plot_error(path, e))?;
        Ok(chart)
    }
}

/// Bars of one colour, under `label` in the legend.
fn labelled_bars(
    chart: &mut Chart,
    bars: impl IntoIterator<Item = Rectangle<(f64, f64)>>,
    label: &str,
    c: RGBColor,
    path: &Path,
) -> anyhow::Result<()> {
    chart
        .draw_series(bars)
        .map_err(|e| plot_error(path, e))?
        .label(label)
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], c.filled()));
    Ok(())
}

fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, path: &Path) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_error(path, e))
}

/// One method's mean running time per component (ms) at each time step.
#[derive(Clone)]
pub struct RunningTime {
    pub method: String,
    /// Component name to its mean per time step (`None` where no step had it).
    pub components: Vec<(String, Vec<Option<f64>>)>,
}

/// Fig. 18: one panel per method, the components stacked per time step.
pub fn running_time(path: &Path, title: &str, methods: &[RunningTime]) -> anyhow::Result<()> {
    let panels = methods.len().max(1);
    let root = SVGBackend::new(path, (360 * panels as u32, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 20))
        .map_err(|e| plot_error(path, e))?;
    let stacked = |rt: &RunningTime, k: usize| {
        rt.components
            .iter()
            .map(|(_, v)| v.get(k).copied().flatten().unwrap_or(0.0))
            .sum::<f64>()
    };
    let steps = methods
        .iter()
        .flat_map(|rt| rt.components.iter().map(|(_, v)| v.len()))
        .max()
        .unwrap_or(1)
        .max(1);
    let top = methods
        .iter()
        .flat_map(|rt| (0..steps).map(move |k| stacked(rt, k)))
        .fold(0.0f64, f64::max);
    for (area, rt) in root.split_evenly((1, panels)).iter().zip(methods) {
        let mut chart = ChartBuilder::on(area)
            .caption(&rt.method, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(-0.5f64..steps as f64 - 0.5, 0.0..(top * 1.1).max(1.0))
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(steps.min(12))
            .x_label_formatter(&|x| format!("{}", x.round() as i64 + 1))
            .x_desc("time step")
            .y_desc("mean time (ms)")
            .draw()
            .map_err(|e| plot_error(path, e))?;
        let mut base = vec![0.0; steps];
        for (c, (name, means)) in rt.components.iter().enumerate() {
            let col = colour(c);
            let bars: Vec<_> = (0..steps)
                .filter_map(|k| {
                    let v = means.get(k).copied().flatten()?;
                    let bar = Rectangle::new(
                        [(k as f64 - 0.35, base[k]), (k as f64 + 0.35, base[k] + v)],
                        col.filled(),
                    );
                    base[k] += v;
                    Some(bar)
                })
                .collect();
            labelled_bars(&mut chart, bars, name, col, path)?;
        }
        draw_legend(&mut chart, path)?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

/// The paper's components (Fig. 18) from a step's stage latencies: each is the sum of its
/// stages (absent stages count as nothing; a component with no stage at all is `None`).
pub const COMPONENTS: [(&str, &[&str]); 4] = [
    ("preprocessing", &["sampler.preprocess", "sampler.normals"]),
    (
        "segmentation",
        &["sampler.segmentation", "sampler.graph", "sampler.pairs"],
    ),
    (
        "belief",
        &[
            "sampler.mcmc",
            "sampler.conditioning",
            "sampler.hallucination",
        ],
    ),
    ("planning", &["planner.total"]),
];

pub fn component_ms(step: &BTreeMap<String, f64>, stages: &[&str]) -> Option<f64> {
    let present: Vec<f64> = stages
        .iter()
        .filter_map(|s| step.get(*s).copied())
        .collect();
    (!present.is_empty()).then(|| present.iter().sum())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plots_are_written_as_svg() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bars = [
            Bar {
                method: "best-segmentation".into(),
                mean: 2.0,
                ci95: [1.5, 2.5],
            },
            Bar {
                method: "pomdp".into(),
                mean: -0.5,
                ci95: [-1.0, 0.0],
            },
        ];
        let p = dir.path().join("bars.svg");
        reward_bars(&p, "clearing", &bars).expect("bars");
        let rewards = vec![
            ("a".to_string(), vec![1.0, 2.0, 2.0]),
            ("b".to_string(), vec![0.0, 2.0]),
        ];
        let d = dir.path().join("dist.svg");
        reward_distribution(&d, "clearing", &rewards).expect("distribution");
        let t = dir.path().join("time.svg");
        let rt = RunningTime {
            method: "pomdp".into(),
            components: vec![
                ("belief".into(), vec![Some(10.0), None]),
                ("planning".into(), vec![Some(200.0), Some(190.0)]),
            ],
        };
        running_time(&t, "clearing", &[rt]).expect("running time");
        for f in [p, d, t] {
            let text = std::fs::read_to_string(&f).expect("svg");
            assert!(text.starts_with("<svg"), "{}", f.display());
            assert!(
                text.contains("pomdp") || text.contains("share"),
                "{}",
                f.display()
            );
        }
    }

    #[test]
    fn a_component_sums_its_stages_and_is_absent_without_any() {
        let step: BTreeMap<String, f64> = [("sampler.mcmc", 8.0), ("sampler.conditioning", 1.0)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        assert_eq!(component_ms(&step, COMPONENTS[2].1), Some(9.0));
        assert_eq!(component_ms(&step, COMPONENTS[3].1), None);
    }
}
