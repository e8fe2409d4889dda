//! Prints the sampler's statistics on a synthetic graph, with this thread's CPU time per run
//! (robust on a loaded machine, unlike wall time):
//! `cargo run --release -p jumble-composition --example diagnose -- 40 [runs] [budget_ms]`
use jumble_composition::{CompositionSampler, SamplerConfig, synthetic};
use jumble_types::time::thread_cpu_ns;

/// This thread's CPU time, in milliseconds.
fn thread_cpu_ms() -> f64 {
    thread_cpu_ns() as f64 * 1e-6
}

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(40);
    let runs: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(10);
    let budget_ms: Option<f64> = args.next().and_then(|a| a.parse().ok());
    let problem = synthetic::patch_graph(n, n * 5 / 2, n as u64).expect("valid");
    let mut cpu = Vec::new();
    let mut wall = Vec::new();
    for seed in 0..runs {
        let config = SamplerConfig {
            seed,
            ..SamplerConfig::default()
        };
        let started = thread_cpu_ms();
        let deadline = budget_ms
            .map(|ms| std::time::Instant::now() + std::time::Duration::from_secs_f64(ms / 1e3));
        let r = CompositionSampler::sample(&problem, &config, deadline).expect("samples");
        cpu.push(thread_cpu_ms() - started);
        wall.push(r.stats.elapsed_ms);
        let s = &r.stats;
        println!(
            "seed {seed}: cpu {:.2} ms, wall {:.2} ms, {:?}, overran {} ({:.3} ms), drawn {}, min ESS {:.0}, CFTP T {} ({} updates, coalesced {}), {:?}; distinct compositions {}",
            cpu[cpu.len() - 1],
            s.elapsed_ms,
            s.stop_reason,
            s.overran_deadline,
            s.overrun_ms,
            s.samples_drawn,
            s.min_ess,
            s.cftp_horizon,
            s.cftp_chain_updates,
            s.coalesced,
            s.time,
            jumble_composition::merge_duplicates(&r.compositions).len()
        );
    }
    cpu.sort_by(f64::total_cmp);
    wall.sort_by(f64::total_cmp);
    println!(
        "n = {n}, E = {}: median cpu {:.2} ms, median wall {:.2} ms over {runs} runs",
        problem.edges().len(),
        cpu[cpu.len() / 2],
        wall[wall.len() / 2]
    );
}
