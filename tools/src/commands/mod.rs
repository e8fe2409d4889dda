//! One module per subcommand; `scene_inputs` holds what the simulated-scene commands share.
pub mod bench_ipc;
pub mod eval_perception;
pub mod latency;
pub mod pomdp;
pub mod run;
pub mod sample;
pub mod scene_inputs;
pub mod services;
pub mod train_pairs;
