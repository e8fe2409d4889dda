//! POMCP simulation throughput on RockSample(7,8) (issue goal: >= 70,000 simulations/s on one
//! core). One iteration = a fresh tree from the initial belief + 20,000 simulations, the work
//! of the first real step (later steps reuse a tree and run the same code).
//!
//! Two groups: `pomcp` measures wall time; `pomcp_cpu` measures the benchmark thread's own CPU
//! time (CLOCK_THREAD_CPUTIME_ID), which is what "on one core" means when the host is shared
//! and the wall clock includes time the thread spent descheduled.
use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{BenchmarkGroup, Criterion, Throughput, criterion_group, criterion_main};
use jumble_pomdp::models::rocksample::RockSample;
use jumble_pomdp::models::tiger::Tiger;
use jumble_pomdp::{OnlineSolver, ParticleBelief, Pomcp, PomcpConfig, SimRng};
use jumble_types::time::thread_cpu_ns;
use rand::SeedableRng;

const SIMULATIONS: u64 = 20_000;

/// CPU time consumed by the calling thread, in nanoseconds.
struct ThreadCpuTime {
    wall: WallTime,
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns().saturating_sub(start)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, value: &u64) -> f64 {
        *value as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // Values are nanoseconds, like wall time, so its formatter applies.
        self.wall.formatter()
    }
}

fn register<M: Measurement>(group: &mut BenchmarkGroup<'_, M>) {
    group.throughput(Throughput::Elements(SIMULATIONS));
    group.sample_size(20);

    let rocksample = RockSample::new(7, 8, 0).expect("valid layout");
    let mut rng = SimRng::seed_from_u64(1);
    let belief = ParticleBelief::from_initial(&rocksample, 1000, &mut rng);
    let mut pomcp = Pomcp::new(&rocksample, PomcpConfig::default());
    group.bench_function("rocksample_7_8_simulations", |b| {
        b.iter(|| {
            pomcp.reset();
            pomcp.run_simulations(&belief, SIMULATIONS).expect("plans")
        })
    });

    let tiger = Tiger::default();
    let belief = ParticleBelief::from_initial(&tiger, 1000, &mut rng);
    let mut pomcp = Pomcp::new(
        &tiger,
        PomcpConfig {
            preferred_prior: None,
            ..PomcpConfig::default()
        },
    );
    group.bench_function("tiger_simulations", |b| {
        b.iter(|| {
            pomcp.reset();
            pomcp.run_simulations(&belief, SIMULATIONS).expect("plans")
        })
    });
}

fn wall(c: &mut Criterion) {
    let mut group = c.benchmark_group("pomcp");
    register(&mut group);
    group.finish();
}

fn cpu(c: &mut Criterion<ThreadCpuTime>) {
    let mut group = c.benchmark_group("pomcp_cpu");
    register(&mut group);
    group.finish();
}

criterion_group!(wall_benches, wall);
criterion_group! {
    name = cpu_benches;
    config = Criterion::default().with_measurement(ThreadCpuTime { wall: WallTime });
    targets = cpu
}
criterion_main!(wall_benches, cpu_benches);
