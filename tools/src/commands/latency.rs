//! `jumble latency RUN_DIR`: per-stage latency percentiles of a run and the Fig. 18-style plot
//! `RUN_DIR/latency.svg` (mean running time per time step, stacked by process).
use std::path::PathBuf;

use super::print_stdout;
use crate::error::{BadInput, CliResult};
use jumble_profiling::{format_table, read_run_dir, report_json, summarize, write_latency_svg};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Run directory written by `jumble run` (it contains steps.jsonl).
    run_dir: PathBuf,
    /// Print JSON (count, p50, p90, p99, max, mean in ms per stage; deadline misses) instead
    /// of the table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> CliResult {
    // Every failure to read the run directory is about the directory the user named.
    let steps = read_run_dir(&args.run_dir).bad_input()?;
    if steps.skipped_truncated_lines > 0 {
        eprintln!(
            "jumble: warning: skipped {} truncated line(s) at the end of {} (a crashed run?)",
            steps.skipped_truncated_lines,
            args.run_dir.join("steps.jsonl").display()
        );
    }
    let summary = summarize(&steps.records);
    let plot = args.run_dir.join("latency.svg");
    write_latency_svg(&plot, &steps.records)?;
    if args.json {
        print_stdout(&format!("{}\n", report_json(&summary)?))?;
    } else {
        print_stdout(&format!(
            "{}plot: {}\n",
            format_table(&summary),
            plot.display()
        ))?;
    }
    Ok(())
}
