//! `jumble eval-perception`: oversegmentation and pair-probability quality on held-out
//! simulated scenes (seeds never used in training; overlaps with the model's training seeds are
//! refused). Reports patch purity, patches per object, split / merged objects, the object
//! precision / recall of the best segmentation (components over connections with P > 0.5),
//! pair ROC AUC, Brier score and ECE (10 bins) for the possible direct connections and for all
//! pairs, per-stage timings, and the belief over compositions the MCMC samples from each frame
//! (the most likely composition's probability, how often it is the true one). `--model` names
//! a shipped model (`in-domain`, `transfer`) or a file; `--catalogue` the scenes' objects.
//! `--json` prints one object (`purity`, `patches_per_object`, `pair_auc`, `brier`, `ece`,
//! `ms_p50`, ..., `compositions`, and `by_task`). Exit code 2 for bad options or input files
//! (the model, the configs).
use anyhow::Context;
use jumble_lab::compositions::CompositionMetrics;
use jumble_lab::eval::{DEFAULT_EVAL_SEED, EvalOptions, EvalReport, evaluate};
use jumble_perception::{EvalMetrics, PairModelChoice};
use jumble_sim::CatalogueChoice;

use super::scene_inputs::{SceneArgs, lab_failure, print_report, progress, score};
use crate::{BadInput, CliResult};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Held-out scenes per task.
    #[arg(long, default_value_t = 50)]
    scenes: u32,
    /// First simulator seed (must not overlap the model's training seeds).
    #[arg(long, default_value_t = DEFAULT_EVAL_SEED)]
    seed: u64,
    /// Pair model: in-domain (the shipped model trained on the bricks), transfer (the shipped
    /// model trained on household objects), or a model file (JSON).
    #[arg(long, default_value = "in-domain")]
    model: PairModelChoice,
    /// The objects of the scenes: bricks, household, or a catalogue file (overrides the
    /// simulator config's `catalogue`).
    #[arg(long)]
    catalogue: Option<CatalogueChoice>,
    #[command(flatten)]
    inputs: SceneArgs,
    /// Hide the table height from the pipeline (RANSAC plane, as for replayed real frames).
    #[arg(long)]
    unknown_table: bool,
    /// The MCMC's weight in [0, 1] of the pairs that cannot be directly connected (overrides
    /// the deployment's `[sampler.belief] indirect_pair_weight`; 1 is the paper's chain).
    #[arg(long)]
    indirect_pair_weight: Option<f64>,
    /// One JSON object on standard output.
    #[arg(long)]
    json: bool,
    /// No per-scene progress on standard error.
    #[arg(long)]
    quiet: bool,
}

fn print_metrics(name: &str, m: &EvalMetrics, c: &CompositionMetrics) {
    println!(
        "{name}: {} frames, {:.1} patches/frame",
        m.frames, m.patches_per_frame
    );
    println!(
        "  patches: purity {:.4} ({:.1}% >= 0.95), {:.2} per object; objects split {:.3} merged {:.3}",
        m.purity,
        100.0 * m.pure_patches,
        m.patches_per_object,
        m.patch_objects_split,
        m.patch_objects_merged
    );
    println!(
        "  connections: {} pairs ({} same): AUC {}, Brier {}, ECE {}",
        m.connection_pairs,
        m.connection_positives,
        score(m.pair_auc),
        score(m.brier),
        score(m.ece)
    );
    println!(
        "  all pairs: {} pairs ({} same): AUC {}, Brier {}, ECE {}",
        m.all_pairs,
        m.all_positives,
        score(m.pair_auc_all),
        score(m.brier_all),
        score(m.ece_all)
    );
    println!(
        "  best segmentation: precision {:.3}, recall {:.3}, objects split {:.3} merged {:.3} (of {})",
        m.best_precision, m.best_recall, m.objects_split, m.objects_merged, m.objects
    );
    println!(
        "  compositions (MCMC, the paper's settings but the pairs' weight above): most likely p mean {:.3} median {:.3}; it is the true one in {:.1}% of frames; true composition p mean {:.3}; {:.1} distinct per frame; objects per frame {:.2} in the most likely, {:.2} true",
        c.map_probability_mean,
        c.map_probability_median,
        100.0 * c.map_is_truth,
        c.truth_probability_mean,
        c.compositions_mean,
        c.map_objects_mean,
        c.true_objects_mean
    );
    let s = &m.stage_ms_p50;
    println!(
        "  ms: p50 {:.2} p90 {:.2} max {:.2}; stage p50: preprocess {:.2}, normals {:.2}, segment {:.2}, graph {:.2}, pairs {:.2}; truncated frames {}",
        m.ms_p50,
        m.ms_p90,
        m.ms_max,
        s.preprocess_ms,
        s.normals_ms,
        s.segment_ms,
        s.graph_ms,
        s.pairs_ms,
        m.truncated_frames
    );
}

pub fn run(args: Args) -> CliResult {
    let model = match &args.model {
        PairModelChoice::File(_) => args.model.load().bad_input()?,
        shipped => shipped.load().context("the shipped pair model")?,
    };
    let mut inputs = args.inputs.load()?;
    if let Some(catalogue) = &args.catalogue {
        inputs.sim.catalogue = catalogue.clone();
        inputs.sim.validate().bad_input()?;
    }
    if let Some(weight) = args.indirect_pair_weight {
        inputs.evidence.indirect_pair_weight = weight;
        inputs
            .evidence
            .validate()
            .map_err(|e| anyhow::anyhow!("--indirect-pair-weight: {e}"))
            .bad_input()?;
    }
    let opts = EvalOptions {
        scenes: args.scenes,
        seed: args.seed,
        tasks: inputs.tasks,
        unknown_table: args.unknown_table,
        model_name: args.model.name(),
        perception: inputs.perception,
        sim: inputs.sim,
        evidence: inputs.evidence,
    };
    let report = evaluate(&model, &opts, &mut progress(args.quiet))
        .map_err(|e| lab_failure(e, "evaluating perception"))?;
    print_report(args.json, &report, print_text)
}

fn print_text(report: &EvalReport) {
    println!(
        "held-out {} seeds {}..{} per task (model {} trained on {} seeds {}..{}){}",
        report.catalogue,
        report.seed,
        report.seed + report.scenes_per_task as u64,
        report.model,
        report.model_training_catalogue,
        report.model_training_seed,
        report.model_training_seed + report.model_training_scenes as u64,
        if report.unknown_table {
            ", table height unknown (RANSAC)"
        } else {
            ""
        }
    );
    println!(
        "MCMC weight of the pairs that cannot be directly connected: {} (1 = the paper's chain)",
        report.indirect_pair_weight
    );
    print_metrics("all tasks", &report.overall, &report.compositions);
    for t in &report.by_task {
        print_metrics(&t.task, &t.metrics, &t.compositions);
    }
}

#[cfg(test)]
mod tests {
    use crate::config::JumbleConfig;
    use crate::error::Exit;
    use jumble_perception::{PairModel, PairModelChoice};
    use jumble_sim::CatalogueChoice;

    fn load(dir: &std::path::Path, text: &str) -> Result<JumbleConfig, String> {
        let path = dir.join("jumble.toml");
        std::fs::write(&path, text).expect("write config");
        JumbleConfig::load(Some(&path)).map_err(|e| {
            assert_eq!(e.exit, Exit::BadInput, "{:#}", e.error);
            format!("{:#}", e.error)
        })
    }

    #[test]
    fn the_config_chooses_the_pair_model_and_the_catalogue_by_name() {
        let dir = tempfile::tempdir().expect("temp dir");
        let named = load(
            dir.path(),
            "[sim]\ncatalogue = \"household\"\n[sampler]\npair_model = \"transfer\"\n",
        )
        .expect("named choices");
        assert_eq!(named.sim.catalogue, CatalogueChoice::Household);
        let model = jumble_sampler::pair_model(&named.sampler).expect("the transfer model");
        assert_eq!(model.training.catalogue, "household");

        // A config that names a model file, as before the names existed, still works.
        let file = dir.path().join("model.json");
        PairModel::embedded().unwrap().save(&file).expect("save");
        let old = load(
            dir.path(),
            &format!("[sampler]\npair_model = \"{}\"\n", file.display()),
        )
        .expect("a model file");
        assert_eq!(old.sampler.pair_model, PairModelChoice::File(file));

        let err = load(dir.path(), "[sampler]\npair_model = \"tranfer\"\n").unwrap_err();
        assert!(err.contains("unknown pair model \"tranfer\""), "{err}");
        let err = load(dir.path(), "[sim]\ncatalogue = \"kitchen\"\n").unwrap_err();
        assert!(err.contains("unknown catalogue \"kitchen\""), "{err}");

        // The defaults are left out of a written config, which therefore hashes as before.
        let text = JumbleConfig::default().to_toml().expect("serialise");
        assert!(
            !text.contains("pair_model") && !text.contains("catalogue"),
            "{text}"
        );
    }
}
