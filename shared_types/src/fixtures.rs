//! Valid example messages for tests (the `fixtures` feature, turned on only from
//! dev-dependencies): a test starts from one of these and changes the fields it is about, so
//! every test of a receiver starts from the same message that passes validation.

use crate::domain::GraspStatus;
use crate::geometry::{Aabb, Intrinsics, Pose};
use crate::messages::{
    ACTION_GRASP, CameraHeader, Grasp, GraspOutcome, PlanAction, PolicyKind, WIRE_VERSION,
    encode_reason,
};

/// A valid 640 x 480 Kinect frame header: identity camera pose, a 40 x 30 x 15 cm workspace
/// around the origin, the table at z = 0, captured at 1000 ns.
pub fn camera_header(frame_id: u64) -> CameraHeader {
    CameraHeader {
        version: WIRE_VERSION,
        width: 640,
        height: 480,
        has_labels: 0,
        frame_id,
        capture_ns: 1000,
        intrinsics: Intrinsics::KINECT_V1,
        world_from_camera: Pose::IDENTITY,
        workspace: Aabb::new([-0.2, -0.15, 0.0], [0.2, 0.15, 0.15]),
        table_z: 0.0,
        episode: 0,
        step: 0,
        _pad: 0,
    }
}

/// A valid best-segmentation grasp of the frame `frame_id` of [`camera_header`]: a 16 mm grasp
/// at the centre of its workspace, moved away, published at 2000 ns.
pub fn plan_action(frame_id: u64) -> PlanAction {
    PlanAction {
        version: WIRE_VERSION,
        kind: ACTION_GRASP,
        destination: 0,
        policy: PolicyKind::BestSegmentation as u8,
        deadline_missed: 0,
        frame_id,
        capture_ns: 1000,
        published_ns: 2000,
        grasp: Grasp {
            centre: [0.0, 0.0, 0.01],
            yaw: 0.0,
            width: 0.016,
            grasp_z: 0.005,
        },
        success_probability: 0.9,
        expected_value: 0.9,
        planning_ms: 1.0,
        solver_iterations: 0,
        hypothesis_mask: [1, 0, 0, 0],
        target_occlusion: 0.0,
        _pad: 0,
    }
}

/// A valid answer of the arm to command `command_id`: lifted and moved, 3 cm closing width,
/// 40 ms, object 3 moved for a reward of 1, the motion ended at 1500 ns.
pub fn grasp_outcome(command_id: u64) -> GraspOutcome {
    GraspOutcome {
        version: WIRE_VERSION,
        status: GraspStatus::Success as u8,
        _pad: [0; 3],
        command_id,
        closing_width: 0.03,
        duration_ms: 40.0,
        moved_object: 3,
        reward: 1.0,
        settled_ns: 1500,
        reason: encode_reason("lifted and moved"),
    }
}

/// How many cases a fuzz property runs: `default` (sized for CI), or `JUMBLE_FUZZ_CASES` when
/// set, for the long runs (`JUMBLE_FUZZ_CASES=200000 cargo test --release -p CRATE fuzz`).
pub fn fuzz_cases(default: u32) -> u32 {
    match std::env::var("JUMBLE_FUZZ_CASES") {
        Ok(text) => text
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("JUMBLE_FUZZ_CASES={text:?} is not a case count")),
        Err(_) => default,
    }
}

/// The proptest config of a fuzz property: [`fuzz_cases`]`(default)` cases and no persistence
/// files (a failure is turned into a named regression test instead).
pub fn fuzz_config(default: u32) -> proptest::test_runner::Config {
    proptest::test_runner::Config {
        cases: fuzz_cases(default),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    }
}

/// The shape of a [`belief`] fixture.
#[derive(Clone, Copy, Debug)]
pub struct BeliefShape {
    /// 1..=MAX_PATCHES patches.
    pub patches: usize,
    pub particles: usize,
    /// Points per patch on a 4 mm grid (the top of a small box); 0: one to four in a row.
    pub points_per_patch: usize,
    /// Seeds the labels, hypothesis counts, hidden objects, edges and geometry.
    pub seed: u64,
}

/// A belief message as a receiver gets it: the header and a 16-byte aligned payload.
#[derive(Clone, Debug)]
pub struct BeliefMessage {
    pub header: crate::belief::BeliefHeader,
    buf: Vec<u128>,
    len: usize,
}

impl BeliefMessage {
    pub fn payload(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.buf)[..self.len]
    }

    pub fn payload_mut(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut(&mut self.buf)[..self.len]
    }

    /// The payload cut to `len` bytes (at most its length; alignment kept).
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }
}

/// A valid learned-perception belief of `shape` over a 64 x 48 image of [`camera_header`]'s
/// workspace: patches of a few points on small boxes on the table, every pair probability,
/// edges between neighbours, particles of random compositions with hidden objects, weights
/// summing to one.
pub fn belief(shape: BeliefShape) -> BeliefMessage {
    use crate::belief::{
        BeliefCounts, EdgeRecord, OccluderRecord, PATCH_OCCLUDERS, PatchPoint, PatchRecord,
        PerceptionMode, sections_mut,
    };
    let mut state = shape.seed ^ 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        // splitmix64
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let n = shape.patches.clamp(1, crate::belief::MAX_PATCHES);
    let particles = shape.particles.clamp(1, 64);
    let sizes: Vec<usize> = (0..n)
        .map(|_| match shape.points_per_patch {
            0 => 1 + (next() % 4) as usize,
            k => k.min(64),
        })
        .collect();
    let side = |size: usize| (size as f64).sqrt().ceil().max(1.0) as usize;
    let hyps: Vec<usize> = (0..particles).map(|_| 1 + (next() as usize) % n).collect();
    let hidden: Vec<usize> = (0..particles).map(|_| (next() % 3) as usize).collect();
    let counts = BeliefCounts {
        patches: n,
        points: sizes.iter().sum(),
        edges: n - 1,
        particles,
        hidden: hidden.iter().sum(),
    };
    let (sections, len) = counts.layout().expect("a fixture within capacity");
    let mut message = BeliefMessage {
        header: crate::belief::BeliefHeader {
            perception: PerceptionMode::Learned as u8,
            frame_id: 1,
            capture_ns: 1000,
            published_ns: 2000,
            samples_drawn: 100,
            min_ess: 10.0,
            elapsed_ms: 5.0,
            width: 64,
            height: 48,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-0.2, -0.15, 0.0], [0.2, 0.15, 0.15]),
            table_z: 0.0,
            ..counts.header(sections)
        },
        buf: vec![0u128; len.div_ceil(16)],
        len,
    };
    let s = sections_mut(message.payload_mut(), &sections).expect("a consistent layout");
    let mut point = 0usize;
    for (i, (patch, &size)) in s.patches.iter_mut().zip(&sizes).enumerate() {
        let centre = [
            -0.15 + 0.3 * (i as f32 / n as f32),
            -0.1 + 0.2 * ((next() % 100) as f32 / 100.0),
            0.01 + 0.03 * ((next() % 100) as f32 / 100.0),
        ];
        let row = side(size);
        for k in 0..size {
            let (u, v) = ((k % row) as f32, (k / row) as f32);
            s.points[point + k] = PatchPoint {
                xyz: [centre[0] + 0.004 * u, centre[1] + 0.004 * v, centre[2]],
                pixel: ((point + k) % (64 * 48)) as u32,
            };
        }
        let red = (next() % 2) as f32;
        *patch = PatchRecord {
            centroid: centre,
            normal: [0.0, 0.0, 1.0],
            mean_rgb: [0.2 + 0.7 * red, 0.1, 0.1],
            redness: red,
            bbox_min: [centre[0], centre[1], centre[2]],
            bbox_max: [
                centre[0] + 0.004 * (side(size) - 1) as f32,
                centre[1] + 0.004 * ((size - 1) / side(size)) as f32,
                centre[2],
            ],
            point_start: point as u32,
            point_count: size as u32,
            border_total: 8,
            border_occluded: 2,
            hidden_volume: 1e-5,
            occluders: [OccluderRecord::NONE; PATCH_OCCLUDERS],
        };
        if i > 0 {
            patch.occluders[0] = OccluderRecord {
                patch: (i - 1) as u16,
                pixels: 2,
            };
        }
        point += size;
    }
    for p in s.pairs.iter_mut() {
        *p = (next() % 1001) as f32 / 1000.0;
    }
    for (i, e) in s.edges.iter_mut().enumerate() {
        *e = EdgeRecord {
            a: i as u16,
            b: (i + 1) as u16,
        };
    }
    write_particles(s, &hyps, &hidden, n, &mut next);
    message
}

/// The particles of [`belief`]: equal weights, `hyps[k]` hypotheses each (every label used),
/// `hidden[k]` hidden objects each.
fn write_particles(
    s: crate::belief::BeliefSectionsMut<'_>,
    hyps: &[usize],
    hidden: &[usize],
    n: usize,
    next: &mut impl FnMut() -> u64,
) {
    use crate::belief::{HiddenRecord, ParticleRecord};
    let particles = hyps.len();
    let mut hidden_start = 0usize;
    for (k, particle) in s.particles.iter_mut().enumerate() {
        *particle = ParticleRecord {
            weight: 1.0 / particles as f32,
            n_hypotheses: hyps[k] as u16,
            n_hidden: hidden[k] as u16,
            hidden_start: hidden_start as u32,
        };
        let row = &mut s.labels[k * n..(k + 1) * n];
        for (patch, label) in row.iter_mut().enumerate() {
            // Every hypothesis label is used: the first ones in order, the rest at random.
            *label = if patch < hyps[k] {
                patch as u16
            } else {
                (next() as usize % hyps[k]) as u16
            };
        }
        for h in &mut s.hidden[hidden_start..hidden_start + hidden[k]] {
            *h = HiddenRecord {
                behind_hypothesis: (next() as usize % hyps[k]) as u16,
                _pad: 0,
                p_attribute: 0.5,
                hidden_volume: 2e-5,
                p_exists: 0.25,
            };
        }
        hidden_start += hidden[k];
    }
}

/// A change of a structured document (TOML or JSON): which node (an index into the nodes in
/// document order, wrapped) and what to do with it.
#[derive(Clone, Debug)]
pub enum Edit {
    /// Replace the node by the `k`-th special value (wrapped).
    Set(usize, usize),
    Delete(usize),
    /// Add a key no section knows.
    Unknown(usize),
    /// Repeat an array element (or put a value in an empty array).
    Repeat(usize),
}

/// A random [`Edit`] of a structured document: mostly a value replaced, sometimes a key deleted,
/// an unknown key added or an array element repeated.
pub fn edit() -> impl proptest::strategy::Strategy<Value = Edit> {
    use proptest::prelude::*;
    prop_oneof![
        6 => (any::<usize>(), any::<usize>()).prop_map(|(n, k)| Edit::Set(n, k)),
        2 => any::<usize>().prop_map(Edit::Delete),
        1 => any::<usize>().prop_map(Edit::Unknown),
        1 => any::<usize>().prop_map(Edit::Repeat),
    ]
}

fn json_special(k: usize) -> serde_json::Value {
    use serde_json::{Value, json};
    let all: [Value; 22] = [
        Value::Null,
        json!(true),
        json!("x"),
        json!(""),
        json!(0),
        json!(1),
        json!(-1),
        json!(2),
        json!(0.5),
        json!(-0.0),
        json!(1e308),
        json!(-1e308),
        json!(1e-308),
        json!(u32::MAX),
        json!(u64::from(u32::MAX) + 1),
        json!(u64::MAX),
        json!(i64::MIN),
        json!([]),
        json!([0, 1]),
        json!({}),
        json!([[0.5]]),
        json!(1.000_000_1),
    ];
    all[k % all.len()].clone()
}

fn nth_json<'a>(
    value: &'a mut serde_json::Value,
    n: &mut usize,
) -> Option<&'a mut serde_json::Value> {
    if *n == 0 {
        return Some(value);
    }
    *n -= 1;
    match value {
        serde_json::Value::Object(o) => o.values_mut().find_map(|v| nth_json(v, n)),
        serde_json::Value::Array(a) => a.iter_mut().find_map(|v| nth_json(v, n)),
        _ => None,
    }
}

fn count_json(value: &serde_json::Value) -> usize {
    1 + match value {
        serde_json::Value::Object(o) => o.values().map(count_json).sum(),
        serde_json::Value::Array(a) => a.iter().map(count_json).sum(),
        _ => 0,
    }
}

/// Apply `edits` to a JSON document (the fuzzers of the JSON file readers).
pub fn edit_json(root: &mut serde_json::Value, edits: &[Edit]) {
    for e in edits {
        let count = count_json(root);
        let mut at = match *e {
            Edit::Set(n, _) | Edit::Delete(n) | Edit::Unknown(n) | Edit::Repeat(n) => n % count,
        };
        let Some(node) = nth_json(root, &mut at) else {
            continue;
        };
        match (e, node) {
            (Edit::Set(_, k), node) => *node = json_special(*k),
            (Edit::Delete(n), serde_json::Value::Object(o)) => {
                if let Some(key) = o.keys().nth(n % o.len().max(1)).cloned() {
                    o.remove(&key);
                }
            }
            (Edit::Delete(_), serde_json::Value::Array(a)) => {
                a.pop();
            }
            (Edit::Unknown(_), serde_json::Value::Object(o)) => {
                o.insert("no_such_key".into(), serde_json::Value::from(1));
            }
            (Edit::Repeat(_), serde_json::Value::Array(a)) => {
                let v = a.last().cloned().unwrap_or(serde_json::Value::from(0.5));
                a.push(v);
            }
            _ => {}
        }
    }
}
