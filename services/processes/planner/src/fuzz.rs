//! Fuzzing of the planner's reading of a belief (proptest; `JUMBLE_FUZZ_CASES` raises the case
//! count, see the README's "Fuzzing"): valid beliefs (`jumble_types::fixtures::belief`) with
//! header fields or payload words overwritten; whatever `BeliefView::parse` accepts is planned
//! on with every policy. The property: planning never panics, and the action it publishes is one
//! control accepts (`PlanAction::validate`).

use super::action_message;
use super::policy::{PlannerConfig, plan};
use jumble_ipc::Budget;
use jumble_types::belief::BeliefView;
use jumble_types::fixtures::{self, BeliefShape, fuzz_cases};
use jumble_types::messages::PolicyKind;
use proptest::prelude::*;
use proptest::test_runner::Config;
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
    #![proptest_config(Config {
        cases: fuzz_cases(100),
        failure_persistence: None,
        ..Config::default()
    })]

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
