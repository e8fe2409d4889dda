//! One module per subcommand; `scene_inputs` holds what the simulated-scene commands share.
pub mod bench_deadlines;
pub mod bench_ipc;
pub mod calibrate;
pub mod calibrate_belief;
pub mod calibrate_grasps;
pub mod depth_noise;
pub mod doctor;
pub mod eval_perception;
pub mod experiment;
pub mod latency;
pub mod perceive;
pub mod pomdp;
pub mod run;
pub mod sample;
pub mod scene_inputs;
pub mod services;
pub mod stats;
pub mod train_pairs;

/// Writes a report to stdout; a closed pipe (`| head`) is not an error.
pub(crate) fn print_stdout(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        Err(err) if err.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(err).context("cannot write to stdout"))
        }
        _ => Ok(()),
    }
}

/// A subcommand's arguments parsed from `argv` (its name first), as clap parses them.
#[cfg(test)]
pub(crate) fn parse_args<A: clap::Args>(argv: &[&str]) -> A {
    #[derive(clap::Parser)]
    struct Command<A: clap::Args> {
        #[command(flatten)]
        args: A,
    }
    <Command<A> as clap::Parser>::parse_from(argv).args
}
