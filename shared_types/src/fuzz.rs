//! Fuzzing of every payload validator (proptest; `JUMBLE_FUZZ_CASES` raises the case counts,
//! see the README's "Fuzzing"). Two kinds of input per type: arbitrary bytes reinterpreted as
//! the `#[repr(C)]` type, and valid messages (the fixtures) with bytes or fields overwritten,
//! since random bytes rarely get past the version check. The property is always the same: the
//! validator never panics, and a message it accepts satisfies what the consumers index with.

use crate::belief::{BeliefHeader, BeliefView, MAX_PATCHES, PerceptionMode};
use crate::domain::{Destination, GraspStatus, Location, Task};
use crate::fixtures::{self, BeliefShape, fuzz_config};
use crate::geometry::PointXYZRGB;
use crate::messages::*;
use crate::{CameraFrame, WireError};
use bytemuck::Pod;
use proptest::prelude::*;

/// One overwrite of a message's bytes: at a (wrapped) offset, a value chosen to hit the edges
/// of what validators check.
#[derive(Clone, Debug)]
pub(crate) enum Mutation {
    Byte(usize, u8),
    U16(usize, u16),
    U32(usize, u32),
    F32(usize, f32),
}

fn special_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        Just(0u32),
        Just(1),
        Just(2),
        Just(u32::from(u16::MAX)),
        Just(u32::MAX),
        Just(u32::MAX / 2 + 1),
        Just(WIRE_VERSION),
        0u32..300,
        any::<u32>(),
    ]
}

fn special_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(f32::MIN_POSITIVE / 2.0),
        Just(-0.0f32),
        Just(0.0f32),
        Just(1.0f32),
        Just(1.000_001f32),
        Just(-1.0f32),
        Just(1e30f32),
        -2.0f32..2.0,
    ]
}

pub(crate) fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(o, v)| Mutation::Byte(o, v)),
        (
            any::<usize>(),
            prop_oneof![Just(u16::MAX), 0u16..300, any::<u16>()]
        )
            .prop_map(|(o, v)| Mutation::U16(o, v)),
        (any::<usize>(), special_u32()).prop_map(|(o, v)| Mutation::U32(o, v)),
        (any::<usize>(), special_f32()).prop_map(|(o, v)| Mutation::F32(o, v)),
    ]
}

/// Apply the overwrites (offsets wrapped into `bytes`, aligned to the value's size, which is
/// where the fields are in these `#[repr(C)]` types).
pub(crate) fn apply(bytes: &mut [u8], mutations: &[Mutation]) {
    fn put(bytes: &mut [u8], offset: usize, value: &[u8]) {
        let n = value.len();
        if bytes.len() < n {
            return;
        }
        let slots = bytes.len() / n;
        let at = (offset % slots) * n;
        bytes[at..at + n].copy_from_slice(value);
    }
    for m in mutations {
        match *m {
            Mutation::Byte(o, v) => put(bytes, o, &[v]),
            Mutation::U16(o, v) => put(bytes, o, &v.to_ne_bytes()),
            Mutation::U32(o, v) => put(bytes, o, &v.to_ne_bytes()),
            Mutation::F32(o, v) => put(bytes, o, &v.to_ne_bytes()),
        }
    }
}

fn mutated<T: Pod>(valid: T, mutations: &[Mutation]) -> T {
    let mut bytes = bytemuck::bytes_of(&valid).to_vec();
    apply(&mut bytes, mutations);
    bytemuck::pod_read_unaligned(&bytes)
}

/// `size_of::<T>()` bytes of `bytes` (cycled) as a `T`.
fn from_bytes<T: Pod>(bytes: &[u8]) -> T {
    let n = size_of::<T>();
    let owned: Vec<u8> = bytes.iter().copied().cycle().take(n).collect();
    bytemuck::pod_read_unaligned(&owned)
}

fn grasp_ok(g: &Grasp) -> bool {
    finite3(g.centre) && g.yaw.is_finite() && g.grasp_z.is_finite() && g.width >= 0.0
}

fn check_camera(h: &CameraHeader, payload_len: usize) {
    let accepted = h.validate(payload_len).is_ok();
    if payload_len <= 4096 {
        let points = vec![PointXYZRGB::INVALID; payload_len];
        let frame = CameraFrame::from_header(h, &points);
        assert_eq!(frame.is_ok(), accepted, "CameraFrame agrees with validate");
        if let Ok(f) = frame {
            assert_eq!(f.width * f.height, f.points.len());
        }
    }
    if accepted {
        assert!(h.width as usize * h.height as usize == payload_len);
        assert!(h.width <= MAX_WIDTH && h.height <= MAX_HEIGHT && payload_len > 0);
        let k = h.intrinsics;
        assert!(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite());
        assert!(h.world_from_camera.is_rigid(1e-3) && h.workspace.is_valid());
        assert!(!h.table_z.is_infinite());
    }
}

fn check_labels(h: &LabelHeader, payload_len: usize) {
    if h.validate(payload_len).is_ok() {
        assert!(h.width as usize * h.height as usize == payload_len);
        assert!(payload_len <= MAX_CLOUD_POINTS && payload_len > 0);
    }
}

fn check_action(a: &PlanAction) {
    if a.validate().is_ok() {
        assert!(a.kind <= ACTION_STOP);
        assert_eq!(Destination::from_code(a.destination), Ok(a.destination()));
        assert!(PolicyKind::from_code(a.policy).is_ok());
        assert!((0.0..=1.0).contains(&a.success_probability));
        assert!((0.0..=1.0).contains(&a.target_occlusion));
        assert!(a.expected_value.is_finite() && a.planning_ms.is_finite());
        if a.kind == ACTION_GRASP {
            assert!(grasp_ok(&a.grasp));
        }
    }
}

fn check_command(c: &GraspCommand) {
    if c.validate().is_ok() {
        assert!(Destination::from_code(c.destination).is_ok());
        assert!(grasp_ok(&c.grasp) && c.opening.is_finite() && c.opening > 0.0);
    }
}

fn check_outcome(o: &GraspOutcome) {
    let reason = decode_reason(&o.reason);
    assert!(reason.len() <= 3 * REASON_LEN);
    if o.validate().is_ok() {
        assert_eq!(GraspStatus::from_code(o.status), Ok(o.status()));
        assert!(o.closing_width.is_finite() && o.duration_ms.is_finite() && o.reward.is_finite());
    }
}

fn check_history(h: &HistoryHeader, entries: &[HistoryEntry]) {
    if h.validate(entries.len()).is_ok() {
        assert!(entries.len() <= MAX_HISTORY && h.cumulative_reward.is_finite());
    }
    for e in entries {
        if e.validate().is_ok() {
            assert!(GraspStatus::from_code(e.status).is_ok());
            assert!(Destination::from_code(e.destination).is_ok());
            assert!(grasp_ok(&e.grasp) && e.target_occlusion.is_finite() && e.reward.is_finite());
        }
    }
}

fn check_world(h: &WorldHeader, objects: &[WorldObject], catalogue_len: usize) {
    if h.validate(objects, catalogue_len).is_ok() {
        assert!(Task::from_code(h.task).is_ok(), "task {}", h.task);
        assert!(objects.len() <= MAX_WORLD_OBJECTS);
        for o in objects {
            assert!(o.id >= 1 && o.id <= u32::from(u16::MAX));
            assert!((o.kind as usize) < catalogue_len);
            assert!(Location::from_code(o.location).is_ok());
            assert!(finite3(o.position) && o.rotation.iter().all(|v| v.is_finite()));
        }
    }
}

fn check_episode(r: &EpisodeRequest, reply: &EpisodeReply) {
    if r.validate().is_ok() {
        assert!(r.task().is_ok());
    }
    let _ = decode_reason(&reply.reason);
}

fn check_stage(s: &StageSample) {
    if let Ok(name) = s.name() {
        assert!(!name.is_empty() && name.len() <= STAGE_NAME_LEN);
        assert!(
            name.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.')
        );
    }
}

fn valid_history_entry() -> HistoryEntry {
    HistoryEntry {
        command_id: 1,
        frame_id: 1,
        episode: 0,
        step: 1,
        grasp: fixtures::plan_action(1).grasp,
        target_occlusion: 0.1,
        status: GraspStatus::Failure as u8,
        destination: 0,
        _pad: [0; 2],
        reward: 0.0,
        moved_object: 0,
        settled_ns: 10,
    }
}

fn valid_world_object(id: u32) -> WorldObject {
    WorldObject {
        id,
        kind: 1,
        position: [0.0, 0.0, 0.01],
        rotation: [0.0, 0.0, 0.0, 1.0],
        location: 0,
        _pad: [0; 3],
    }
}

fn valid_world_header() -> WorldHeader {
    WorldHeader {
        version: WIRE_VERSION,
        episode: 1,
        step: 2,
        task: Task::Search.code(),
        world_seq: 3,
        settled_ns: 4,
        scene_seed: 5,
    }
}

fn valid_command() -> GraspCommand {
    GraspCommand {
        version: WIRE_VERSION,
        destination: 1,
        _pad: [0; 3],
        command_id: 1,
        frame_id: 1,
        grasp: fixtures::plan_action(1).grasp,
        opening: 0.03,
        _pad2: 0,
    }
}

/// Every fixed message, each from its valid example with `m` applied.
fn check_all_mutated(m: &[Mutation], payload_len: usize) {
    let camera = mutated(fixtures::camera_header(1), m);
    check_camera(&camera, payload_len);
    check_camera(&camera, camera.width as usize * camera.height as usize);
    let labels = mutated(
        LabelHeader {
            version: WIRE_VERSION,
            width: 64,
            height: 48,
            _pad: 0,
            frame_id: 1,
        },
        m,
    );
    check_labels(&labels, labels.width as usize * labels.height as usize);
    check_labels(&labels, payload_len);
    check_action(&mutated(fixtures::plan_action(1), m));
    check_command(&mutated(valid_command(), m));
    check_outcome(&mutated(fixtures::grasp_outcome(1), m));
    let history = mutated(
        HistoryHeader {
            version: WIRE_VERSION,
            episode: 0,
            steps: 1,
            episode_done: 0,
            last_frame_id: 1,
            cumulative_reward: 1.0,
            _pad: 0,
        },
        m,
    );
    let entries = [valid_history_entry(), mutated(valid_history_entry(), m)];
    check_history(&history, &entries);
    let objects = [valid_world_object(1), mutated(valid_world_object(2), m)];
    check_world(&mutated(valid_world_header(), m), &objects, 3);
    check_world(&valid_world_header(), &objects, 3);
    check_episode(
        &mutated(EpisodeRequest::new(1, 7, Task::Clearing), m),
        &mutated(bytemuck::Zeroable::zeroed(), m),
    );
    check_stage(&mutated(StageSample::new(1, "sampler.mcmc", 5, 10), m));
}

/// What the planner and the grasp model read of an accepted belief: every index in range.
pub(crate) fn check_belief_invariants(view: &BeliefView<'_>) {
    let h = view.header;
    let n = view.patches.len();
    assert!(n <= MAX_PATCHES);
    assert!(PerceptionMode::from_code(h.perception).is_ok());
    assert!(h.world_from_camera.is_rigid(1e-3) && h.workspace.is_valid());
    let pixels = h.width as u64 * h.height as u64;
    for (i, p) in view.patches.iter().enumerate() {
        let points = view.patch_points(i);
        assert!(!points.is_empty() && points.len() == p.point_count as usize);
        assert!(p.point_range().len() == points.len());
        assert!(
            points
                .iter()
                .all(|q| finite3(q.xyz) && u64::from(q.pixel) < pixels)
        );
        assert!((0.0..=1.0).contains(&p.occlusion()));
        for o in p.occluders.iter().filter(|o| !o.is_none()) {
            assert!((o.patch as usize) < n && o.patch as usize != i);
        }
    }
    for i in 0..n {
        for j in i + 1..n {
            assert!((0.0..=1.0).contains(&view.pair(i, j)));
        }
    }
    assert!(view.edges.iter().all(|e| e.a < e.b && (e.b as usize) < n));
    for (k, p) in view.particles.iter().enumerate() {
        assert!(p.weight.is_finite() && p.weight >= 0.0);
        let nh = p.n_hypotheses as usize;
        assert!(view.labels_of(k).iter().all(|&l| (l as usize) < nh));
        assert!(
            view.hidden_of(k)
                .iter()
                .all(|o| (o.behind_hypothesis as usize) < nh)
        );
    }
    if !view.particles.is_empty() {
        assert!((h.best_particle as usize) < view.particles.len());
    }
}

fn shape() -> impl Strategy<Value = BeliefShape> {
    (1usize..24, 1usize..8, 0usize..30, any::<u64>()).prop_map(
        |(patches, particles, points_per_patch, seed)| BeliefShape {
            patches,
            particles,
            points_per_patch,
            seed,
        },
    )
}

proptest! {
    #![proptest_config(fuzz_config(2000))]

    /// Arbitrary bytes as every fixed message type, with an arbitrary payload length.
    #[test]
    fn fuzz_fixed_messages_random_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 1..256),
        payload_len in prop_oneof![0usize..5000, Just(640 * 480), any::<usize>()],
        catalogue_len in 0usize..5,
    ) {
        let mut camera: CameraHeader = from_bytes(&bytes);
        check_camera(&camera, payload_len);
        // The version alone stops random bytes; the rest deserves random bytes too.
        camera.version = WIRE_VERSION;
        check_camera(&camera, payload_len);
        check_labels(&from_bytes(&bytes), payload_len);
        let mut action: PlanAction = from_bytes(&bytes);
        check_action(&action);
        action.version = WIRE_VERSION;
        check_action(&action);
        check_command(&from_bytes(&bytes));
        check_outcome(&from_bytes(&bytes));
        let entries: Vec<HistoryEntry> = (0..payload_len % 4)
            .map(|k| from_bytes(&bytes[k.min(bytes.len() - 1)..]))
            .collect();
        check_history(&from_bytes(&bytes), &entries);
        let objects: Vec<WorldObject> = (0..payload_len % 4)
            .map(|k| from_bytes(&bytes[k.min(bytes.len() - 1)..]))
            .collect();
        let mut world: WorldHeader = from_bytes(&bytes);
        check_world(&world, &objects, catalogue_len);
        world.version = WIRE_VERSION;
        check_world(&world, &objects, catalogue_len);
        check_episode(&from_bytes(&bytes), &from_bytes(&bytes));
        check_stage(&from_bytes(&bytes));
    }

    /// The valid example of every fixed message with a few fields overwritten.
    #[test]
    fn fuzz_fixed_messages_mutated(
        mutations in proptest::collection::vec(mutation(), 1..4),
        payload_len in prop_oneof![Just(640 * 480), 0usize..5000],
    ) {
        check_all_mutated(&mutations, payload_len);
    }

    /// Random header bytes and a random payload: parse never panics.
    #[test]
    fn fuzz_belief_random_bytes(
        header in proptest::collection::vec(any::<u8>(), size_of::<BeliefHeader>()),
        payload in proptest::collection::vec(any::<u128>(), 0..64),
        valid_version in any::<bool>(),
    ) {
        let mut header: BeliefHeader = from_bytes(&header);
        if valid_version {
            header.version = WIRE_VERSION;
        }
        if let Ok(view) = BeliefView::parse(&header, bytemuck::cast_slice(&payload)) {
            check_belief_invariants(&view);
        }
    }

    /// A valid belief is accepted; with header fields or payload bytes overwritten (or the
    /// payload cut short) it is rejected or still satisfies every invariant.
    #[test]
    fn fuzz_belief_mutated(
        shape in shape(),
        header_mutations in proptest::collection::vec(mutation(), 0..3),
        payload_mutations in proptest::collection::vec(mutation(), 0..4),
        cut in prop_oneof![3 => Just(usize::MAX), 1 => any::<usize>()],
    ) {
        let mut message = fixtures::belief(shape);
        let view = BeliefView::parse(&message.header, message.payload());
        prop_assert!(view.is_ok(), "the valid belief is refused: {:?}", view.err());
        check_belief_invariants(&view.unwrap());
        let header = mutated(message.header, &header_mutations);
        apply(message.payload_mut(), &payload_mutations);
        if cut != usize::MAX {
            let len = message.payload().len();
            message.truncate(cut % (len + 1));
        }
        match BeliefView::parse(&header, message.payload()) {
            Ok(view) => check_belief_invariants(&view),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}

#[test]
fn a_world_with_an_unknown_task_is_refused() {
    let header = WorldHeader {
        task: 2,
        ..valid_world_header()
    };
    assert_eq!(
        header.validate(&[valid_world_object(1)], 3),
        Err(WireError::Field {
            field: "task",
            reason: "unknown task code"
        })
    );
}

#[test]
fn the_fixture_belief_is_valid_for_every_shape() {
    for patches in [1, 2, 7, MAX_PATCHES] {
        for particles in [1, 3, 64] {
            let message = fixtures::belief(BeliefShape {
                patches,
                particles,
                points_per_patch: 9,
                seed: 11,
            });
            let view = BeliefView::parse(&message.header, message.payload())
                .expect("a valid fixture belief");
            check_belief_invariants(&view);
        }
    }
}
