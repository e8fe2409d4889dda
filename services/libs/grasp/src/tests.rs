//! Scenario tests across synthesis, blocking, quality, success and history.

// `[0..n]` is a list of one patch range, not a collected range.
#![allow(clippy::single_range_in_vec_init)]

use std::f32::consts::{FRAC_PI_2, PI};
use std::ops::Range;

use crate::synthetic::SyntheticBox;
use crate::*;

const TABLE_Z: f32 = 0.1;
const BRICK: [f32; 3] = [0.032, 0.016, 0.0192];

fn brick(x: f32, y: f32, yaw: f32) -> SyntheticBox {
    SyntheticBox {
        centre: [x, y],
        bottom_z: TABLE_Z,
        yaw,
        size: BRICK,
    }
}

/// Flat point array and per-patch ranges from per-patch point lists.
fn scene(patches: &[Vec<[f32; 3]>]) -> (Vec<[f32; 3]>, Vec<Range<u32>>) {
    let mut points = Vec::new();
    let mut ranges = Vec::new();
    for patch in patches {
        let start = points.len() as u32;
        points.extend_from_slice(patch);
        ranges.push(start..points.len() as u32);
    }
    (points, ranges)
}

/// Deterministic pseudo-noise in [-amplitude, amplitude] (sensor-like jitter).
fn jitter(points: &mut [[f32; 3]], amplitude: f32) {
    let mut state = 0x1234_5678_9abc_def0u64;
    for p in points.iter_mut() {
        for v in p.iter_mut() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            *v += amplitude * ((state >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0);
        }
    }
}

fn line_angle_difference(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

/// The prior success model (0.9 unoccluded, 0.4 occluded, times quality, no width terms):
/// round numbers for the geometry and history scenarios; the fitted terms have their own tests.
fn model() -> GraspModel {
    GraspModel::new(GraspModelConfig {
        occlusion: OcclusionModel::PRIOR,
        width: WidthModel::NONE,
        quality: QualityModel::NONE,
        ..Default::default()
    })
    .unwrap()
}

fn synthesize_one(points: &[[f32; 3]]) -> Result<HypothesisGrasp, GraspError> {
    let ranges = [0..points.len() as u32];
    let cloud = PatchCloud::new(points, &ranges).unwrap();
    model().synthesizer().synthesize(&cloud, &[0], TABLE_Z)
}

fn check_brick_grasp(b: &SyntheticBox, grasp: &GraspCandidate) {
    assert!(
        (grasp.width - 0.016).abs() < 0.003,
        "yaw {}: width {}",
        b.yaw,
        grasp.width
    );
    let expected_closing = b.yaw + FRAC_PI_2;
    let yaw_error = line_angle_difference(grasp.yaw, expected_closing);
    assert!(
        yaw_error < 5f32.to_radians(),
        "yaw {}: closing {} off by {yaw_error}",
        b.yaw,
        grasp.yaw
    );
    assert!(grasp.yaw > -FRAC_PI_2 && grasp.yaw <= FRAC_PI_2);
    let centre_error = (grasp.centre[0] - b.centre[0]).hypot(grasp.centre[1] - b.centre[1]);
    // PC2's cells quantise the footprint: up to half a 4 mm cell of centroid bias when an edge
    // falls on a cell boundary.
    assert!(
        centre_error < 0.0025,
        "yaw {}: centre off by {centre_error}",
        b.yaw
    );
    // Centre height: about the cloud's centroid height (between table and top).
    assert!(
        grasp.centre[2] > TABLE_Z && grasp.centre[2] < b.top_z(),
        "{:?}",
        grasp.centre
    );
    assert!((grasp.hypothesis_top_z - b.top_z()).abs() < 0.002);
    assert!(
        (grasp.grasp_height
            - (grasp.hypothesis_top_z - GraspModelConfig::default().synthesis.grasp_depth))
            .abs()
            < 1e-6
    );
    for contact in grasp.contacts {
        // Contacts lie on the two long sides, near the middle of the brick.
        let (dx, dy) = (contact[0] - b.centre[0], contact[1] - b.centre[1]);
        let along = dx * b.yaw.cos() + dy * b.yaw.sin();
        let across = -dx * b.yaw.sin() + dy * b.yaw.cos();
        assert!(
            along.abs() < 0.004,
            "contact {contact:?} {along} along the long axis"
        );
        assert!(
            (across.abs() - 0.008).abs() < 0.002,
            "contact {contact:?} {across} across"
        );
    }
}

#[test]
fn brick_is_grasped_across_its_narrow_side_at_any_yaw() {
    for yaw in [0.0, 0.3, 0.7, 1.2, FRAC_PI_2, 2.0, 2.8, -0.5, -1.4] {
        let b = brick(0.31, -0.12, yaw);
        let grasp = synthesize_one(&b.sample(0.0015)).unwrap();
        check_brick_grasp(&b, &grasp.candidate);
        assert!(model().fits_gripper(&grasp.candidate));
    }
}

#[test]
fn noisy_brick_is_still_grasped_across_its_narrow_side() {
    for yaw in [0.1, 1.0, 2.5] {
        let b = brick(-0.2, 0.05, yaw);
        let mut points = b.sample(0.0012);
        jitter(&mut points, 0.001);
        let grasp = synthesize_one(&points).unwrap();
        check_brick_grasp(&b, &grasp.candidate);
    }
}

#[test]
fn uniform_density_step_matters_for_uneven_sampling() {
    // Densely sampled side walls on one long side only pull the plain centroid sideways; PC2's
    // centroid (one point per cell) stays near the footprint centre.
    let b = brick(0.0, 0.0, 0.0);
    let mut points = b.sample(0.0015);
    for k in 0..400 {
        let u = -0.016 + 0.032 * (k % 40) as f32 / 39.0;
        points.push([u, 0.008, TABLE_Z + 0.0192 * (k / 40) as f32 / 10.0]);
    }
    let plain_centroid_y = points.iter().map(|p| p[1]).sum::<f32>() / points.len() as f32;
    assert!(plain_centroid_y > 0.002, "test premise: {plain_centroid_y}");
    let grasp = synthesize_one(&points).unwrap();
    assert!(
        grasp.candidate.centre[1].abs() < 0.0015,
        "{:?}",
        grasp.candidate.centre
    );
    check_brick_grasp(&b, &grasp.candidate);
}

#[test]
fn wide_object_is_infeasible() {
    let wide = SyntheticBox {
        centre: [0.0, 0.0],
        bottom_z: TABLE_Z,
        yaw: 0.4,
        size: [0.08, 0.05, 0.03],
    };
    let (points, ranges) = scene(&[wide.sample(0.002)]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = model();
    let grasp = model
        .synthesizer()
        .synthesize(&cloud, &[0], TABLE_Z)
        .unwrap();
    assert!(
        (grasp.candidate.width - 0.05).abs() < 0.004,
        "{}",
        grasp.candidate.width
    );
    assert!(!model.fits_gripper(&grasp.candidate));
    let p = model.success_probability(&grasp.candidate, &grasp, 0.0, GraspConstraints::default());
    assert_eq!(p, 0.0);
    let evaluation = model
        .evaluate(&cloud, &[vec![0u32]], &[0.0], TABLE_Z, &GraspHistory::new())
        .unwrap();
    assert_eq!(evaluation.success.get(0, 0), 0.0);
}

#[test]
fn brick_lying_on_a_contact_blocks_the_grasp() {
    let target = brick(0.0, 0.0, 0.0);
    // Across the target at its +y long side, on top of it: covers the +y contact.
    let on_top = SyntheticBox {
        centre: [0.0, 0.012],
        bottom_z: target.top_z(),
        yaw: FRAC_PI_2,
        size: BRICK,
    };
    let far = brick(0.0, 0.05, 0.0); // 3.4 cm gap beyond the +y side
    let near_low = SyntheticBox {
        centre: [0.0, 0.02],
        bottom_z: TABLE_Z,
        yaw: 0.0,
        size: [0.03, 0.02, 0.004], // flat, below the grasp height
    };
    let (points, ranges) = scene(&[
        target.sample(0.0015),
        on_top.sample(0.0015),
        far.sample(0.0015),
        near_low.sample(0.0015),
    ]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = model();
    let index = ObstacleIndex::build(&cloud, &model.config().blocking);
    let grasp = model
        .synthesizer()
        .synthesize(&cloud, &[0], TABLE_Z)
        .unwrap();
    check_brick_grasp(&target, &grasp.candidate);
    assert!(index.is_blocked(&grasp.candidate, &[0]).unwrap());
    // The lying brick is what blocks: moving it would clear the way.
    let mut in_the_way = Vec::new();
    assert!(
        index
            .blocking_patches(&grasp.candidate, &[0], &mut in_the_way)
            .unwrap()
    );
    assert_eq!(in_the_way, vec![1]);
    // With the lying brick counted as part of the hypothesis, the remaining others (the far
    // brick and the low flat object) do not block.
    assert!(!index.is_blocked(&grasp.candidate, &[0, 1]).unwrap());
    assert!(
        index
            .blocking_patches(&grasp.candidate, &[0, 1], &mut in_the_way)
            .unwrap()
    );
    assert!(in_the_way.is_empty());
    let (points2, ranges2) = scene(&[
        target.sample(0.0015),
        far.sample(0.0015),
        near_low.sample(0.0015),
    ]);
    let cloud2 = PatchCloud::new(&points2, &ranges2).unwrap();
    let index2 = ObstacleIndex::build(&cloud2, &model.config().blocking);
    assert!(!index2.is_blocked(&grasp.candidate, &[0]).unwrap());
    // A brick standing right beside the contact side (3 mm gap) does block.
    let beside = brick(0.0, 0.019, 0.0);
    let (points3, ranges3) = scene(&[target.sample(0.0015), beside.sample(0.0015)]);
    let cloud3 = PatchCloud::new(&points3, &ranges3).unwrap();
    let index3 = ObstacleIndex::build(&cloud3, &model.config().blocking);
    assert!(index3.is_blocked(&grasp.candidate, &[0]).unwrap());
    // Through the planner's matrix: success 0 for the blocked target, positive for the top brick.
    let evaluation = model
        .evaluate(
            &cloud,
            &[vec![0u32], vec![1]],
            &[0.0, 0.0],
            TABLE_Z,
            &GraspHistory::new(),
        )
        .unwrap();
    assert_eq!(evaluation.success.get(0, 0), 0.0);
    assert!(
        evaluation.success.get(1, 1) > 0.85,
        "{}",
        evaluation.success.get(1, 1)
    );
}

#[test]
fn grasp_quality_same_shifted_and_disjoint() {
    let model = model();
    let x_box = brick(0.0, 0.0, 0.0);
    let shifted_box = brick(0.005, 0.0, 0.0); // 5 mm along the long axis, overlapping
    let disjoint_box = brick(0.1, 0.0, 0.0);
    let (points, ranges) = scene(&[
        x_box.sample(0.0015),
        shifted_box.sample(0.0015),
        disjoint_box.sample(0.0015),
    ]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let mut synthesizer = model.synthesizer();
    let x = synthesizer.synthesize(&cloud, &[0], TABLE_Z).unwrap();
    let y = synthesizer.synthesize(&cloud, &[1], TABLE_Z).unwrap();
    let far = synthesizer.synthesize(&cloud, &[2], TABLE_Z).unwrap();
    assert_eq!(model.grasp_quality(&x.candidate, &x), 1.0);
    let q = model.grasp_quality(&y.candidate, &x);
    // x1 is X's far end along the long axis: |c_X - x1| is the 16 mm half length, up to one
    // 4 mm cell more because the footprint is cell-resolved; |c_Y - x1| is 5 mm longer.
    assert!(q > 16.0 / 21.0 - 0.02 && q < 20.0 / 25.0 + 0.02, "{q}");
    assert!(q > 0.0 && q < 1.0);
    // Further shifts lower the quality monotonically.
    let shifts = [0.002f32, 0.006, 0.01, 0.014];
    let mut previous = 1.0;
    for shift in shifts {
        let (p, r) = scene(&[x_box.sample(0.0015), brick(shift, 0.0, 0.0).sample(0.0015)]);
        let c = PatchCloud::new(&p, &r).unwrap();
        let target = synthesizer.synthesize(&c, &[0], TABLE_Z).unwrap();
        let other = synthesizer.synthesize(&c, &[1], TABLE_Z).unwrap();
        let q = model.grasp_quality(&other.candidate, &target);
        assert!(
            q < previous && q > 0.0,
            "shift {shift}: {q} after {previous}"
        );
        previous = q;
    }
    assert_eq!(model.grasp_quality(&far.candidate, &x), 0.0);
    assert_eq!(model.grasp_quality(&x.candidate, &far), 0.0);
    // Success probability multiplies in the occlusion model.
    let p = model.success_probability(&y.candidate, &x, 0.5, GraspConstraints::default());
    assert!(
        (p - model.success_of(q, 0.5, y.candidate.width, model.fits(&y.candidate, &x))).abs()
            < 1e-6
    );
    let blocked = GraspConstraints {
        blocked: true,
        ..Default::default()
    };
    assert_eq!(
        model.success_probability(&y.candidate, &x, 0.5, blocked),
        0.0
    );
}

#[test]
fn grasp_of_a_part_applies_to_the_whole() {
    // A brick split into two patches (left and right half): the grasp of the whole brick
    // applied to one half is poor-to-zero, while the grasp of one half crosses the whole.
    let b = brick(0.0, 0.0, 0.0);
    let points = b.sample(0.0015);
    let (left, right): (Vec<_>, Vec<_>) = points.iter().partition(|p| p[0] < 0.0);
    let (points, ranges) = scene(&[left, right]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = model();
    let mut synthesizer = model.synthesizer();
    let whole = synthesizer.synthesize(&cloud, &[0, 1], TABLE_Z).unwrap();
    let half = synthesizer.synthesize(&cloud, &[0], TABLE_Z).unwrap();
    check_brick_grasp(&b, &whole.candidate);
    let q = model.grasp_quality(&half.candidate, &whole);
    assert!(q > 0.3 && q < 1.0, "{q}");
}

/// A grasp made for part of an object wider than the open fingers seldom lifts the object: the
/// fingers come down on it. Its quality on the whole is positive (Fig. 8 looks at the centroids
/// only); `fits` is what brings in the quality model's `unfit` term.
#[test]
fn a_grasp_for_a_part_seldom_lifts_a_whole_too_wide_for_the_fingers() {
    let b = SyntheticBox {
        centre: [0.0, 0.0],
        bottom_z: TABLE_Z,
        yaw: 0.0,
        size: [0.06, 0.03, 0.0192],
    };
    let points = b.sample(0.0015);
    // The left part is 24 mm wide along x and 30 mm along y: its grasp closes along x.
    let (left, right): (Vec<_>, Vec<_>) = points.iter().partition(|p| p[0] < -0.006);
    let (points, ranges) = scene(&[left, right]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = GraspModel::new(GraspModelConfig {
        quality: QualityModel {
            unfit: -3.0,
            ..QualityModel::NONE
        },
        ..GraspModelConfig::default()
    })
    .unwrap();
    let mut synthesizer = model.synthesizer();
    let whole = synthesizer.synthesize(&cloud, &[0, 1], TABLE_Z).unwrap();
    let part = synthesizer.synthesize(&cloud, &[0], TABLE_Z).unwrap();
    assert!(
        part.candidate.yaw.abs() < 0.2,
        "closes along x: {:?}",
        part.candidate
    );
    assert!(model.fits(&part.candidate, &part));
    assert!(
        model.fits(&whole.candidate, &whole),
        "{:?}",
        whole.candidate
    );
    assert!(!model.fits(&part.candidate, &whole));
    let q = model.grasp_quality(&part.candidate, &whole);
    assert!(q > 0.0);
    let p = model.success_probability(&part.candidate, &whole, 0.0, GraspConstraints::default());
    let (w, occ) = (part.candidate.width, 0.0);
    assert!((p - model.success_of(q, occ, w, false)).abs() < 1e-6);
    // logistic(z - 3) / logistic(z) for the fitted z of an unoccluded 2.4 cm grasp.
    let ratio = p / model.success_of(q, occ, w, true);
    assert!(ratio > 0.05 && ratio < 0.3, "{ratio}");
    let evaluation = model
        .evaluate(
            &cloud,
            &[vec![0], vec![0, 1]],
            &[0.0, 0.0],
            TABLE_Z,
            &GraspHistory::new(),
        )
        .unwrap();
    assert!(
        (evaluation.success.get(0, 1) - p).abs() < 1e-6,
        "the part's grasp on the whole"
    );
    assert!(evaluation.success.get(1, 1) > 0.5, "the whole's own grasp");
}

#[test]
fn history_rule_needs_a_change_of_occlusion() {
    let config = HistoryConfig::default();
    let b = brick(0.0, 0.0, 0.3);
    let grasp = synthesize_one(&b.sample(0.0015)).unwrap().candidate;
    let other = synthesize_one(&brick(0.05, 0.0, 0.3).sample(0.0015))
        .unwrap()
        .candidate;
    let mut history = GraspHistory::new();
    assert!(!history.rules_out(&grasp, 0.2, &config));
    let failure = GraspRecord {
        grasp,
        target_occlusion: 0.2,
        succeeded: false,
    };
    assert!(history.record(failure, &config));
    assert!(history.rules_out(&grasp, 0.2, &config));
    assert!(history.rules_out(&grasp, 0.24, &config));
    assert!(!history.rules_out(&grasp, 0.3, &config));
    assert!(!history.rules_out(&grasp, f32::NAN, &config));
    assert!(!history.rules_out(&other, 0.2, &config));
    // A recomputed grasp with a tiny numerical difference is the same grasp.
    let mut nudged = grasp;
    nudged.centre[0] += 0.0005;
    nudged.yaw = crate::synthesis::normalise_line_angle(nudged.yaw + PI - 0.01);
    assert!(history.rules_out(&nudged, 0.2, &config));
    // A repeated failure at the same occlusion is not stored again (unique grasps, Eq. 2) ...
    assert!(!history.record(failure, &config));
    // ... but one at a changed occlusion is.
    assert!(history.record(
        GraspRecord {
            target_occlusion: 0.5,
            ..failure
        },
        &config
    ));
    assert_eq!(history.failed().count(), 2);
    // Successes never rule anything out.
    let mut successes = GraspHistory::new();
    successes.record(
        GraspRecord {
            succeeded: true,
            ..failure
        },
        &config,
    );
    assert!(!successes.rules_out(&grasp, 0.2, &config));
    // And the planner's matrix respects the rule.
    let (points, ranges) = scene(&[b.sample(0.0015)]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = model();
    let fresh = model
        .evaluate(&cloud, &[vec![0u32]], &[0.2], TABLE_Z, &GraspHistory::new())
        .unwrap();
    assert!(fresh.success.get(0, 0) > 0.8);
    let ruled_out = model
        .evaluate(&cloud, &[vec![0u32]], &[0.2], TABLE_Z, &history)
        .unwrap();
    assert_eq!(ruled_out.success.get(0, 0), 0.0);
    let changed = model
        .evaluate(&cloud, &[vec![0u32]], &[0.35], TABLE_Z, &history)
        .unwrap();
    assert!(changed.success.get(0, 0) > 0.5);
}

/// The borders of three patches, 100 pixels each, `occluded` of them occluded.
fn borders(occluded: u32) -> [PatchBorder; 3] {
    [PatchBorder {
        occluded,
        total: 100,
    }; 3]
}

#[test]
fn history_likelihood_penalises_hypotheses_a_failed_grasp_should_have_lifted() {
    let b = brick(0.0, 0.0, 0.0);
    let points = b.sample(0.0015);
    // Split off the left fifth, away from where the whole brick's grasp line runs.
    let (left, right): (Vec<_>, Vec<_>) = points.iter().partition(|p| p[0] < -0.01);
    let far = brick(0.2, 0.1, 1.0);
    let (points, ranges) = scene(&[left, right, far.sample(0.0015)]);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let model = model();
    let whole = model
        .synthesizer()
        .synthesize(&cloud, &[0, 1], TABLE_Z)
        .unwrap();
    let mut history = GraspHistory::new();
    history.record(
        GraspRecord {
            grasp: whole.candidate,
            target_occlusion: 0.0,
            succeeded: false,
        },
        &model.config().history,
    );
    let (clear, occluded) = (borders(0), borders(100));
    let likelihood_of = |borders, history| {
        HistoryLikelihood::new(model.clone(), cloud, borders, &[], TABLE_Z, history)
    };
    let likelihood = likelihood_of(&clear, &history).unwrap();
    // The whole brick: a failed quality-1 grasp at occlusion 0 has probability 1 - 0.9.
    let whole_ll = likelihood.log_likelihood(&[0, 1]);
    assert!((whole_ll - 0.1f64.ln()).abs() < 1e-3, "{whole_ll}");
    // The larger part: the grasp crosses it off-centre, so its failure is less surprising.
    let part_ll = likelihood.log_likelihood(&[1]);
    assert!(part_ll > whole_ll && part_ll < -0.01, "{part_ll}");
    // The left fifth: the grasp line misses it, no evidence.
    let end_ll = likelihood.log_likelihood(&[0]);
    assert!(end_ll.abs() < 1e-5, "{end_ll}");
    // The far brick: no evidence.
    let far_ll = likelihood.log_likelihood(&[2]);
    assert!(far_ll.abs() < 1e-5, "{far_ll}");
    // Occlusion makes the failure more plausible.
    let occluded_likelihood = likelihood_of(&occluded, &history).unwrap();
    let occluded_ll = occluded_likelihood.log_likelihood(&[0, 1]);
    assert!((occluded_ll - 0.6f64.ln()).abs() < 1e-3, "{occluded_ll}");
    // Invalid members: error in the strict form, no evidence in the sampler form.
    assert!(likelihood.try_log_likelihood(&[1, 0]).is_err());
    assert_eq!(likelihood.log_likelihood(&[7]), 0.0);
    // No failures: exactly zero without synthesising anything.
    let no_failures = GraspHistory::new();
    let empty = likelihood_of(&clear, &no_failures).unwrap();
    assert_eq!(empty.log_likelihood(&[0, 1]), 0.0);
    // One border entry per patch is required.
    assert!(likelihood_of(&clear[..2], &history).is_err());
}

#[test]
fn degenerate_inputs_give_errors_not_panics() {
    let model = model();
    let mut synthesizer = model.synthesizer();
    let nan = f32::NAN;
    let patches = vec![
        vec![],                                                            // 0: empty
        vec![[0.0, 0.0, 0.2]],                                             // 1: one point
        vec![[nan, 0.0, 0.2], [0.0, nan, 0.1], [0.0, 0.0, f32::INFINITY]], // 2: all non-finite
        vec![[0.01, 0.01, 0.15]; 5], // 3: five identical points
        vec![[0.0, 0.0, 0.1], [0.0, 0.0, 0.1], [500.0, 0.0, 0.1]], // 4: a far outlier
    ];
    let mut noisy = brick(0.1, 0.1, 0.2).sample(0.0015);
    for i in (0..noisy.len()).step_by(7) {
        noisy[i][i % 3] = nan;
    }
    let mut all = patches.clone();
    all.push(noisy); // 5: a brick with NaN points mixed in
    let (points, ranges) = scene(&all);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[0], TABLE_Z),
        Err(GraspError::TooFewPoints { found: 0, .. })
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[1], TABLE_Z),
        Err(GraspError::TooFewPoints { found: 1, .. })
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[2], TABLE_Z),
        Err(GraspError::TooFewPoints {
            found: 0,
            non_finite: 3,
            ..
        })
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[], TABLE_Z),
        Err(GraspError::EmptyHypothesis)
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[9], TABLE_Z),
        Err(GraspError::PatchOutOfRange { .. })
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[5], nan),
        Err(GraspError::NonFiniteTable { .. })
    ));
    assert!(matches!(
        synthesizer.synthesize(&cloud, &[4], TABLE_Z),
        Err(GraspError::ExtentTooLarge { .. })
    ));
    let point_like = synthesizer.synthesize(&cloud, &[3], TABLE_Z).unwrap();
    assert_eq!(point_like.candidate.width, 0.0);
    assert!(point_like.candidate.yaw.is_finite());
    assert_eq!(model.grasp_quality(&point_like.candidate, &point_like), 1.0);
    let with_nans = synthesizer.synthesize(&cloud, &[5], TABLE_Z).unwrap();
    check_brick_grasp(&brick(0.1, 0.1, 0.2), &with_nans.candidate);
    // The whole matrix over every hypothesis, including the broken ones.
    let hypotheses: Vec<Vec<u32>> = (0..6).map(|i| vec![i]).collect();
    let evaluation = model
        .evaluate(
            &cloud,
            &hypotheses,
            &[0.0; 6],
            TABLE_Z,
            &GraspHistory::new(),
        )
        .unwrap();
    assert!(evaluation.grasps[0].is_err() && evaluation.grasps[5].is_ok());
    assert!(evaluation.success.row(0).iter().all(|&s| s == 0.0));
    assert!(evaluation.success.get(5, 5) > 0.8);
    assert!(
        model
            .evaluate(
                &cloud,
                &hypotheses,
                &[0.0; 5],
                TABLE_Z,
                &GraspHistory::new()
            )
            .is_err()
    );
    // An index over nothing but non-finite points.
    let junk = [[nan; 3]; 4];
    let junk_ranges = [0..4];
    let junk_cloud = PatchCloud::new(&junk, &junk_ranges).unwrap();
    let index = ObstacleIndex::build(&junk_cloud, &model.config().blocking);
    assert!(!index.is_blocked(&with_nans.candidate, &[0]).unwrap());
    // A grasp with non-finite geometry is treated as blocked.
    let mut broken = with_nans.candidate;
    broken.contacts[0][0] = nan;
    broken.centre[0] = nan;
    let real_index = ObstacleIndex::build(&cloud, &model.config().blocking);
    assert!(real_index.is_blocked(&broken, &[5]).unwrap());
    // ... and no move clears its way.
    let mut in_the_way = vec![7];
    assert!(
        !real_index
            .blocking_patches(&broken, &[5], &mut in_the_way)
            .unwrap()
    );
    assert!(in_the_way.is_empty());
    assert_eq!(model.grasp_quality(&broken, &with_nans), 0.0);
}

#[test]
fn end_to_end_restricted_action_set_over_a_pile() {
    // Five bricks in a row, one split into two patches; hypotheses: every brick, the two halves
    // separately, and the halves joined.
    let bricks: Vec<SyntheticBox> = (0..5)
        .map(|i| brick(0.05 * i as f32, 0.0, 0.4 * i as f32))
        .collect();
    let mut patches: Vec<Vec<[f32; 3]>> = Vec::new();
    for (i, b) in bricks.iter().enumerate() {
        let points = b.sample(0.0015);
        if i == 2 {
            let (l, r): (Vec<_>, Vec<_>) = points.iter().partition(|p| {
                (p[0] - b.centre[0]) * b.yaw.cos() + (p[1] - b.centre[1]) * b.yaw.sin() < 0.0
            });
            patches.push(l);
            patches.push(r);
        } else {
            patches.push(points);
        }
    }
    let (points, ranges) = scene(&patches);
    let cloud = PatchCloud::new(&points, &ranges).unwrap();
    let hypotheses: Vec<Vec<u32>> = vec![
        vec![0],
        vec![1],
        vec![2],
        vec![3],
        vec![2, 3],
        vec![4],
        vec![5],
    ];
    let probabilities = [1.0, 1.0, 0.3, 0.3, 0.7, 1.0, 1.0];
    let model = model();
    let evaluation = model
        .evaluate(
            &cloud,
            &hypotheses,
            &[0.0; 7],
            TABLE_Z,
            &GraspHistory::new(),
        )
        .unwrap();
    let set = restricted_action_set(&evaluation.success, &probabilities, 5).unwrap();
    assert_eq!(set.chosen.len(), 5);
    // The joined brick is worth more than either half; the halves' own grasps are not chosen.
    assert!(set.chosen.contains(&4), "{:?}", set.chosen);
    for whole in [0, 1, 5, 6] {
        assert!(set.chosen.contains(&whole), "{:?}", set.chosen);
    }
    let all: Vec<usize> = (0..7).collect();
    let full = expected_success(&evaluation.success, &probabilities, &all).unwrap();
    assert!(set.expected_success <= full + 1e-9 && set.expected_success > 0.9 * full);
}

/// Worst closing-direction error (degrees), width error and centre error (m) over a sweep of
/// yaws and positions, for bricks seen from one side (top, one long and one short side face),
/// with jitter and a scrambled point order.
fn one_sided_sweep(density: UniformDensity) -> (f32, f32, f32) {
    let mut config = GraspModelConfig::default();
    config.synthesis.uniform_density = density;
    let model = GraspModel::new(config).unwrap();
    let mut synthesizer = model.synthesizer();
    let (mut yaw_worst, mut width_worst, mut centre_worst) = (0f32, 0f32, 0f32);
    for k in 0..36 {
        let yaw = (5.0 * k as f32).to_radians();
        for (x, y) in [(0.0f32, 0.0f32), (0.1013, -0.0371)] {
            let b = brick(x, y, yaw);
            let (cos, sin) = (yaw.cos(), yaw.sin());
            let mut points: Vec<[f32; 3]> = b
                .sample(0.0015)
                .into_iter()
                .filter(|p| {
                    let (dx, dy) = (p[0] - x, p[1] - y);
                    let (u, v) = (dx * cos + dy * sin, -dx * sin + dy * cos);
                    let on_top = p[2] > b.top_z() - 1e-4;
                    on_top || u > 0.0159 || v > 0.0079 // hidden: the -u and -v side faces
                })
                .collect();
            jitter(&mut points, 0.0007);
            let n = points.len();
            for i in 0..n {
                points.swap(i, (i * 7919 + 13) % n);
            }
            let ranges = [0..n as u32];
            let cloud = PatchCloud::new(&points, &ranges).unwrap();
            let g = synthesizer
                .synthesize(&cloud, &[0], TABLE_Z)
                .unwrap()
                .candidate;
            yaw_worst = yaw_worst.max(line_angle_difference(g.yaw, yaw + FRAC_PI_2).to_degrees());
            width_worst = width_worst.max((g.width - 0.016).abs());
            centre_worst = centre_worst.max((g.centre[0] - x).hypot(g.centre[1] - y));
        }
    }
    (yaw_worst, width_worst, centre_worst)
}

#[test]
fn closing_direction_is_accurate_for_one_sided_views() {
    let (yaw, width, centre) = one_sided_sweep(UniformDensity::InverseLocalDensity);
    let (grid_yaw, grid_width, grid_centre) = one_sided_sweep(UniformDensity::OccupancyGrid);
    eprintln!("inverse density: yaw {yaw:.2} deg, width {width:.4} m, centre {centre:.4} m");
    eprintln!(
        "occupancy grid:  yaw {grid_yaw:.2} deg, width {grid_width:.4} m, centre {grid_centre:.4} m"
    );
    assert!(
        yaw < 3.0 && width < 0.003 && centre < 0.002,
        "{yaw} {width} {centre}"
    );
    assert!(
        yaw < grid_yaw,
        "the default should beat the grid: {yaw} vs {grid_yaw}"
    );
    assert!(
        grid_width < 0.003 && grid_centre < 0.003,
        "{grid_width} {grid_centre}"
    );
}

#[test]
fn a_neighbour_under_a_finger_blocks_but_one_beyond_the_fingers_does_not() {
    // Brick long in x, so it is grasped across y: contacts at y = +-8 mm, the fingers' inner
    // faces 3 mm (half control's opening margin) and outer faces 11 mm (+ 8 mm thick fingers)
    // beyond them, at 11 and 19 mm; the flat end of the tip (3 mm bevel) spans 14 to 16 mm.
    let target = brick(0.0, 0.0, 0.0);
    let model = model();
    // Near face under the flat end; under the bevel only (pushed aside); beyond the finger.
    for (gap_centre_y, blocked) in [(0.021, true), (0.025, false), (0.045, false)] {
        // A taller neighbour long in x whose near face is at gap_centre_y - 8 mm.
        let neighbour = SyntheticBox {
            centre: [0.0, gap_centre_y],
            bottom_z: TABLE_Z,
            yaw: 0.0,
            size: [0.032, 0.016, 0.04],
        };
        let (points, ranges) = scene(&[target.sample(0.0015), neighbour.sample(0.0015)]);
        let cloud = PatchCloud::new(&points, &ranges).unwrap();
        let grasp = model
            .synthesizer()
            .synthesize(&cloud, &[0], TABLE_Z)
            .unwrap();
        let index = ObstacleIndex::build(&cloud, &model.config().blocking);
        assert_eq!(
            index.is_blocked(&grasp.candidate, &[0]).unwrap(),
            blocked,
            "neighbour at y = {gap_centre_y}"
        );
    }
}

/// Found by the planner's fuzzing (`fuzz_plan_on_mutated_beliefs`): a finite but absurd point
/// (x = 1e30 m, or -1e30 m) in a hypothesis overflowed the footprint's cell count (and the
/// cell index) instead of being an extent too large.
#[test]
fn a_point_far_away_is_an_extent_too_large_not_an_overflow() {
    for far in [1e30f32, -1e30, 1e18] {
        let mut points: Vec<[f32; 3]> = (0..30)
            .map(|k| {
                [
                    0.001 * (k % 6) as f32,
                    0.001 * (k / 6) as f32,
                    TABLE_Z + 0.02,
                ]
            })
            .collect();
        points[7][0] = far;
        match synthesize_one(&points) {
            Err(GraspError::ExtentTooLarge { .. }) => {}
            other => panic!("x = {far}: {other:?}"),
        }
    }
}
