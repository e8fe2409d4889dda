//! Fuzzing of the planner's reading of a belief (proptest; `JUMBLE_FUZZ_CASES` raises the case
//! count, see the README's "Fuzzing"): valid beliefs (`jumble_types::fixtures::belief`) with
//! header fields or payload words overwritten; whatever `BeliefView::parse` accepts is planned
//! on with every policy. The property: planning never panics, and the action it publishes is one
//! control accepts (`PlanAction::validate`).

use super::action_message;
use super::policy::{PlannerConfig, plan};
use jumble_ipc::Budget;
use jumble_types::belief::BeliefView;
use jumble_types::fixtures::{self, BeliefShape, fuzz_config};
use jumble_types::messages::PolicyKind;
use proptest::prelude::*;
use std::time::{Duration, Instant};

/// A 4-byte word to write over a field: the edges of what validation checks.
fn word() -> impl Strategy<Value = [u8; 4]> {
    prop_oneof![
        Just(f32::NAN.to_ne_bytes()),
        Just(f32::INFINITY.to_ne_bytes()),
        Just(0.0f32.to_ne_bytes()),
        Just(1.0f32.to_ne_bytes()),
        Just((-0.0f32).to_ne_bytes()),
        Just(1e30f32.to_ne_bytes()),
        (-1.0f32..2.0).prop_map(f32::to_ne_bytes),
        Just(0u32.to_ne_bytes()),
        Just(u32::MAX.to_ne_bytes()),
        (0u32..300).prop_map(u32::to_ne_bytes),
        (0u16..300, 0u16..300).prop_map(|(a, b)| {
            let [a0, a1] = a.to_ne_bytes();
            let [b0, b1] = b.to_ne_bytes();
            [a0, a1, b0, b1]
        }),
        any::<[u8; 4]>(),
    ]
}

fn overwrite(bytes: &mut [u8], writes: &[(usize, [u8; 4])]) {
    let words = bytes.len() / 4;
    if words == 0 {
        return;
    }
    for (at, w) in writes {
        let at = (at % words) * 4;
        bytes[at..at + 4].copy_from_slice(w);
    }
}

proptest! {
    #![proptest_config(fuzz_config(100))]

    #[test]
    fn fuzz_plan_on_mutated_beliefs(
        patches in 1usize..10,
        particles in 1usize..5,
        seed in any::<u64>(),
        header_writes in proptest::collection::vec((any::<usize>(), word()), 0..2),
        payload_writes in proptest::collection::vec((any::<usize>(), word()), 0..4),
        policy in 0u8..4,
    ) {
        let mut message = fixtures::belief(BeliefShape { patches, particles, points_per_patch: 25, seed });
        let mut header = message.header;
        overwrite(bytemuck::bytes_of_mut(&mut header), &header_writes);
        overwrite(message.payload_mut(), &payload_writes);
        let Ok(view) = BeliefView::parse(&header, message.payload()) else {
            return Ok(());
        };
        let config = PlannerConfig {
            policy: PolicyKind::from_code(policy).expect("a policy code"),
            budget_ms: 20.0,
            ..PlannerConfig::default()
        };
        let model = jumble_grasp::GraspModel::new(config.grasp.clone()).expect("the default model");
        let budget = Budget::start(config.budget_ms);
        let deadline = Instant::now() + Duration::from_millis(20);
        let decision = plan(&view, &[], &model, &config, deadline);
        let action = action_message(&decision, &config, &view, &budget);
        let valid = action.validate();
        prop_assert!(valid.is_ok(), "{:?} from {:?}: {:?}", action, decision, valid.err());
    }
}

/// Found by the long run of `fuzz_plan_on_mutated_beliefs`: two patches of one hypothesis whose
/// `border_total` add up past u32::MAX (valid: the belief only needs occluded <= total)
/// overflowed the hypothesis' border count.
#[test]
fn border_counts_past_u32_max_do_not_overflow() {
    let mut message = fixtures::belief(BeliefShape {
        patches: 3,
        particles: 1,
        points_per_patch: 25,
        seed: 5,
    });
    let s = message.header.sections[jumble_types::belief::SECTION_PATCHES];
    let patches: &mut [jumble_types::belief::PatchRecord] = bytemuck::cast_slice_mut(
        &mut message.payload_mut()[s.offset as usize..(s.offset + s.len) as usize],
    );
    for p in patches.iter_mut() {
        p.border_total = u32::MAX;
        p.border_occluded = u32::MAX / 2;
    }
    // One hypothesis of all three patches in the only particle.
    let l = message.header.sections[jumble_types::belief::SECTION_LABELS];
    message.payload_mut()[l.offset as usize..(l.offset + l.len) as usize].fill(0);
    let p = message.header.sections[jumble_types::belief::SECTION_PARTICLES];
    let particles: &mut [jumble_types::belief::ParticleRecord] = bytemuck::cast_slice_mut(
        &mut message.payload_mut()[p.offset as usize..(p.offset + p.len) as usize],
    );
    particles[0].n_hypotheses = 1;
    particles[0].n_hidden = 0;
    let view = BeliefView::parse(&message.header, message.payload()).expect("a valid belief");
    for policy in PolicyKind::ALL {
        let config = PlannerConfig {
            policy,
            budget_ms: 20.0,
            ..PlannerConfig::default()
        };
        let model = jumble_grasp::GraspModel::new(config.grasp.clone()).expect("model");
        let budget = Budget::start(config.budget_ms);
        let decision = plan(
            &view,
            &[],
            &model,
            &config,
            Instant::now() + Duration::from_millis(20),
        );
        let action = action_message(&decision, &config, &view, &budget);
        assert!(action.validate().is_ok(), "{policy:?}: {action:?}");
    }
}
