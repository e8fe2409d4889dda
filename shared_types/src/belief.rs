//! `belief/particles`: one self-describing message per frame.
//!
//! The user header ([`BeliefHeader`]) carries the counts, the sampler's quality report and a table
//! of sections; the payload is a byte slice (16-byte aligned) in which each section is an array
//! of `Pod` records cast with bytemuck:
//!
//! | section | records | count |
//! |---|---|---|
//! | patches | [`PatchRecord`] | `n_patches` |
//! | points | [`PatchPoint`] (world frame + pixel index) | `n_points` |
//! | pairs | `f32` P(same object), upper triangle row-major | `n_patches (n_patches - 1) / 2` |
//! | edges | [`EdgeRecord`] possible direct connections | `n_edges` |
//! | particles | [`ParticleRecord`] | `n_particles` |
//! | labels | `u16` hypothesis label per patch per particle | `n_particles * n_patches` |
//! | hidden | [`HiddenRecord`] hallucinated hidden objects | `n_hidden` |
//!
//! [`BeliefCounts::layout`] computes offsets for a writer; [`BeliefView::parse`] validates every field of
//! a received message before handing out typed slices.

use crate::domain::wire_codes;
use crate::error::{WireError, fail_if, item_fails_if};
use crate::geometry::{Aabb, Pose};
use crate::messages::{WIRE_VERSION, check_calibration, finite3};
use bytemuck::{Pod, Zeroable};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

pub const MAX_PATCHES: usize = 256;
pub const MAX_BELIEF_POINTS: usize = 640 * 480;
pub const MAX_EDGES: usize = 8 * MAX_PATCHES;
pub const MAX_PARTICLES: usize = 4096;
pub const MAX_HIDDEN: usize = 4 * MAX_PARTICLES;
/// Sections start on this alignment inside the payload.
pub const SECTION_ALIGN: usize = 16;

/// Largest payload a belief message can need (for the publisher's slice capacity).
pub const MAX_BELIEF_BYTES: usize = {
    const fn a(n: usize) -> usize {
        n.div_ceil(SECTION_ALIGN) * SECTION_ALIGN
    }
    a(MAX_PATCHES * size_of::<PatchRecord>())
        + a(MAX_BELIEF_POINTS * size_of::<PatchPoint>())
        + a(MAX_PATCHES * (MAX_PATCHES - 1) / 2 * 4)
        + a(MAX_EDGES * size_of::<EdgeRecord>())
        + a(MAX_PARTICLES * size_of::<ParticleRecord>())
        + a(MAX_PARTICLES * MAX_PATCHES * 2)
        + a(MAX_HIDDEN * size_of::<HiddenRecord>())
};

// The publisher reserves this much shared memory once per loan slot; keep it bounded.
const _: () = assert!(MAX_BELIEF_BYTES < 16 * 1024 * 1024);

wire_codes! {
    /// How the patches and probabilities were made.
    pub enum PerceptionMode: u8, field "perception" {
        /// Patches and the single composition from ground-truth labels (an upper bound).
        Oracle = 0 => "oracle",
        /// Oversegmentation + learned pair probabilities + MCMC.
        Learned = 1 => "learned",
    }
}

/// Offset and byte length of one section inside the payload.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::Section"))]
pub struct Section {
    pub offset: u32,
    pub len: u32,
}

pub const SECTION_PATCHES: usize = 0;
pub const SECTION_POINTS: usize = 1;
pub const SECTION_PAIRS: usize = 2;
pub const SECTION_EDGES: usize = 3;
pub const SECTION_PARTICLES: usize = 4;
pub const SECTION_LABELS: usize = 5;
pub const SECTION_HIDDEN: usize = 6;
pub const N_SECTIONS: usize = 7;
const SECTION_NAMES: [&str; N_SECTIONS] = [
    "patches",
    "points",
    "pairs",
    "edges",
    "particles",
    "labels",
    "hidden",
];

/// User header of `belief/particles`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::BeliefHeader"))]
pub struct BeliefHeader {
    pub version: u32,
    pub n_patches: u32,
    pub n_points: u32,
    pub n_edges: u32,
    pub n_particles: u32,
    pub n_hidden: u32,
    /// Index of the most likely composition (the "best segmentation").
    pub best_particle: u32,
    /// [`PerceptionMode`] code.
    pub perception: u8,
    /// 1 when CFTP coalesced (the first sample is exact up to the starting states).
    pub coalesced: u8,
    pub deadline_missed: u8,
    /// 1 when patches were dropped because the frame had more than [`MAX_PATCHES`].
    pub truncated: u8,
    pub frame_id: u64,
    pub capture_ns: u64,
    pub published_ns: u64,
    pub samples_drawn: u64,
    pub min_ess: f32,
    pub elapsed_ms: f32,
    pub width: u32,
    pub height: u32,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    pub table_z: f32,
    pub episode: u32,
    pub step: u32,
    pub _pad: u32,
    pub sections: [Section; N_SECTIONS],
}

crate::messages::zeroed_default!(BeliefHeader);

/// One oversegmentation patch (all coordinates in the world frame).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::PatchRecord"))]
pub struct PatchRecord {
    pub centroid: [f32; 3],
    pub normal: [f32; 3],
    /// Mean colour, each channel in [0, 1].
    pub mean_rgb: [f32; 3],
    /// Fraction of the patch's points classified red, in [0, 1].
    pub redness: f32,
    pub bbox_min: [f32; 3],
    pub bbox_max: [f32; 3],
    pub point_start: u32,
    pub point_count: u32,
    /// Border pixels of the patch, and how many of them are occluded by a nearer patch.
    pub border_total: u32,
    pub border_occluded: u32,
    /// Hidden volume behind the patch (m^3), for hallucinating hidden objects.
    pub hidden_volume: f32,
    /// The patches that occlude the most of this patch's border, most first (unused slots are
    /// [`OccluderRecord::NONE`]): the planner recomputes a hypothesis' occlusion when it plans
    /// to move one of them.
    pub occluders: [OccluderRecord; PATCH_OCCLUDERS],
}

/// Occluders recorded per patch.
pub const PATCH_OCCLUDERS: usize = 4;

/// Border pixels of a patch occluded by one other patch.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::OccluderRecord"))]
pub struct OccluderRecord {
    /// Index of the occluding patch, or `u16::MAX` for an unused slot.
    pub patch: u16,
    /// Occluded border pixels it accounts for (saturated at `u16::MAX`).
    pub pixels: u16,
}

impl OccluderRecord {
    /// An unused slot.
    pub const NONE: OccluderRecord = OccluderRecord {
        patch: u16::MAX,
        pixels: 0,
    };

    /// The `PATCH_OCCLUDERS` largest of `(patch, pixels)` counts, largest first (ties by
    /// patch), scaled down if needed so that together they account for at most `occluded`
    /// pixels (the counts of a border scan may count a pixel once per neighbour).
    pub fn top(counts: &[(u16, u32)], occluded: u32) -> [OccluderRecord; PATCH_OCCLUDERS] {
        let mut sorted: Vec<(u16, u32)> = counts.iter().copied().filter(|c| c.1 > 0).collect();
        sorted.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let all: u64 = sorted.iter().map(|c| u64::from(c.1)).sum();
        let scale = if all > u64::from(occluded) {
            f64::from(occluded) / all as f64
        } else {
            1.0
        };
        let mut out = [OccluderRecord::NONE; PATCH_OCCLUDERS];
        for (slot, &(patch, pixels)) in out.iter_mut().zip(&sorted) {
            let scaled = (f64::from(pixels) * scale).floor() as u32;
            *slot = OccluderRecord {
                patch,
                pixels: scaled.min(u32::from(u16::MAX)) as u16,
            };
        }
        out
    }

    /// Whether the slot is unused.
    pub fn is_none(&self) -> bool {
        self.patch == u16::MAX
    }
}

impl PatchRecord {
    /// The indices of this patch's points in the message's point section.
    pub fn point_range(&self) -> std::ops::Range<u32> {
        self.point_start..self.point_start + self.point_count
    }

    pub fn occlusion(&self) -> f32 {
        if self.border_total == 0 {
            0.0
        } else {
            self.border_occluded as f32 / self.border_total as f32
        }
    }
}

/// One point of a patch: world-frame position and the pixel it came from (`v * width + u`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::PatchPoint"))]
pub struct PatchPoint {
    pub xyz: [f32; 3],
    pub pixel: u32,
}

/// A possible direct connection between two patches (`a < b`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::EdgeRecord"))]
pub struct EdgeRecord {
    pub a: u16,
    pub b: u16,
}

/// One weighted composition. Its per-patch labels are the `index`-th row of the labels section.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::ParticleRecord"))]
pub struct ParticleRecord {
    pub weight: f32,
    pub n_hypotheses: u16,
    pub n_hidden: u16,
    /// First hidden object of this particle in the hidden section.
    pub hidden_start: u32,
}

/// A hallucinated hidden object behind one hypothesis of one particle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::HiddenRecord"))]
pub struct HiddenRecord {
    pub behind_hypothesis: u16,
    pub _pad: u16,
    /// Prior probability that the hidden object has the task attribute (red).
    pub p_attribute: f32,
    pub hidden_volume: f32,
    /// Probability with which the hidden object was hallucinated.
    pub p_exists: f32,
}

/// Counts of a belief message; computes its section offsets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BeliefCounts {
    pub patches: usize,
    pub points: usize,
    pub edges: usize,
    pub particles: usize,
    pub hidden: usize,
}

impl BeliefCounts {
    /// The header of a message of these counts laid out as `sections` (from [`Self::layout`]);
    /// everything else zero, for the publisher to fill in from its frame and report.
    pub fn header(&self, sections: [Section; N_SECTIONS]) -> BeliefHeader {
        BeliefHeader {
            version: WIRE_VERSION,
            n_patches: self.patches as u32,
            n_points: self.points as u32,
            n_edges: self.edges as u32,
            n_particles: self.particles as u32,
            n_hidden: self.hidden as u32,
            sections,
            ..BeliefHeader::default()
        }
    }

    pub fn pairs(&self) -> usize {
        self.patches * self.patches.saturating_sub(1) / 2
    }

    pub fn check_capacity(&self) -> Result<(), WireError> {
        let caps = [
            ("patches", self.patches, MAX_PATCHES),
            ("points", self.points, MAX_BELIEF_POINTS),
            ("edges", self.edges, MAX_EDGES),
            ("particles", self.particles, MAX_PARTICLES),
            ("hidden objects", self.hidden, MAX_HIDDEN),
        ];
        for (what, got, max) in caps {
            if got > max {
                return Err(WireError::Capacity { what, got, max });
            }
        }
        Ok(())
    }

    fn section_bytes(&self) -> [usize; N_SECTIONS] {
        [
            self.patches * size_of::<PatchRecord>(),
            self.points * size_of::<PatchPoint>(),
            self.pairs() * size_of::<f32>(),
            self.edges * size_of::<EdgeRecord>(),
            self.particles * size_of::<ParticleRecord>(),
            self.particles * self.patches * size_of::<u16>(),
            self.hidden * size_of::<HiddenRecord>(),
        ]
    }

    /// Section table and total payload bytes.
    pub fn layout(&self) -> Result<([Section; N_SECTIONS], usize), WireError> {
        self.check_capacity()?;
        let mut sections = [Section::default(); N_SECTIONS];
        let mut offset = 0usize;
        for (k, bytes) in self.section_bytes().into_iter().enumerate() {
            sections[k] = Section {
                offset: offset as u32,
                len: bytes as u32,
            };
            offset += bytes.div_ceil(SECTION_ALIGN) * SECTION_ALIGN;
        }
        Ok((sections, offset))
    }
}

/// Index of pair (i, j), i != j, in the packed upper triangle of `n` patches.
pub fn pair_index(n: usize, i: usize, j: usize) -> usize {
    let (a, b) = if i < j { (i, j) } else { (j, i) };
    a * (2 * n - a - 1) / 2 + (b - a - 1)
}

/// Mutable typed sections of a payload being written (after [`BeliefCounts::layout`]).
pub struct BeliefSectionsMut<'a> {
    pub patches: &'a mut [PatchRecord],
    pub points: &'a mut [PatchPoint],
    pub pairs: &'a mut [f32],
    pub edges: &'a mut [EdgeRecord],
    pub particles: &'a mut [ParticleRecord],
    pub labels: &'a mut [u16],
    pub hidden: &'a mut [HiddenRecord],
}

/// Split a zeroed, 16-byte aligned payload into its typed sections.
pub fn sections_mut<'a>(
    payload: &'a mut [u8],
    sections: &[Section; N_SECTIONS],
) -> Result<BeliefSectionsMut<'a>, WireError> {
    fn take<'b, T: Pod>(
        rest: &mut &'b mut [u8],
        cursor: &mut usize,
        s: Section,
        name: &'static str,
    ) -> Result<&'b mut [T], WireError> {
        let start = s.offset as usize;
        if start < *cursor {
            return Err(WireError::Section {
                section: name,
                reason: "overlaps the previous section",
            });
        }
        let skip = start - *cursor;
        let taken = std::mem::take(rest);
        if taken.len() < skip + s.len as usize {
            return Err(WireError::Section {
                section: name,
                reason: "outside the payload",
            });
        }
        let (_, tail) = taken.split_at_mut(skip);
        let (mine, tail) = tail.split_at_mut(s.len as usize);
        *rest = tail;
        *cursor = start + s.len as usize;
        bytemuck::try_cast_slice_mut(mine).map_err(|_| WireError::Section {
            section: name,
            reason: "misaligned or wrong size",
        })
    }
    let mut rest: &mut [u8] = payload;
    let mut cursor = 0usize;
    Ok(BeliefSectionsMut {
        patches: take(&mut rest, &mut cursor, sections[0], SECTION_NAMES[0])?,
        points: take(&mut rest, &mut cursor, sections[1], SECTION_NAMES[1])?,
        pairs: take(&mut rest, &mut cursor, sections[2], SECTION_NAMES[2])?,
        edges: take(&mut rest, &mut cursor, sections[3], SECTION_NAMES[3])?,
        particles: take(&mut rest, &mut cursor, sections[4], SECTION_NAMES[4])?,
        labels: take(&mut rest, &mut cursor, sections[5], SECTION_NAMES[5])?,
        hidden: take(&mut rest, &mut cursor, sections[6], SECTION_NAMES[6])?,
    })
}

/// A validated, borrowed view of a received belief message.
#[derive(Clone, Copy, Debug)]
pub struct BeliefView<'a> {
    pub header: &'a BeliefHeader,
    pub patches: &'a [PatchRecord],
    pub points: &'a [PatchPoint],
    pub pairs: &'a [f32],
    pub edges: &'a [EdgeRecord],
    pub particles: &'a [ParticleRecord],
    pub labels: &'a [u16],
    pub hidden: &'a [HiddenRecord],
}

fn unit_interval(v: f32) -> bool {
    v.is_finite() && (0.0..=1.0).contains(&v)
}

impl<'a> BeliefView<'a> {
    /// Validate every field of an untrusted message.
    pub fn parse(header: &'a BeliefHeader, payload: &'a [u8]) -> Result<Self, WireError> {
        if header.version != WIRE_VERSION {
            return Err(WireError::Version {
                got: header.version,
                want: WIRE_VERSION,
            });
        }
        let counts = BeliefCounts {
            patches: header.n_patches as usize,
            points: header.n_points as usize,
            edges: header.n_edges as usize,
            particles: header.n_particles as usize,
            hidden: header.n_hidden as usize,
        };
        counts.check_capacity()?;
        let want_bytes = counts.section_bytes();
        let mut sections: [&'a [u8]; N_SECTIONS] = [&[]; N_SECTIONS];
        let mut prev_end = 0usize;
        for k in 0..N_SECTIONS {
            let s = header.sections[k];
            let name = SECTION_NAMES[k];
            if s.len as usize != want_bytes[k] {
                return Err(WireError::Section {
                    section: name,
                    reason: "length does not match the header counts",
                });
            }
            let start = s.offset as usize;
            let end = start
                .checked_add(s.len as usize)
                .ok_or(WireError::Section {
                    section: name,
                    reason: "offset overflow",
                })?;
            if !start.is_multiple_of(SECTION_ALIGN) {
                return Err(WireError::Section {
                    section: name,
                    reason: "offset not 16-byte aligned",
                });
            }
            if start < prev_end {
                return Err(WireError::Section {
                    section: name,
                    reason: "overlaps the previous section",
                });
            }
            if end > payload.len() {
                return Err(WireError::Section {
                    section: name,
                    reason: "extends past the payload",
                });
            }
            sections[k] = &payload[start..end];
            prev_end = end;
        }
        fn cast<'b, T: Pod>(bytes: &'b [u8], name: &'static str) -> Result<&'b [T], WireError> {
            bytemuck::try_cast_slice(bytes).map_err(|_| WireError::Section {
                section: name,
                reason: "misaligned payload",
            })
        }
        let view = BeliefView {
            header,
            patches: cast(sections[SECTION_PATCHES], "patches")?,
            points: cast(sections[SECTION_POINTS], "points")?,
            pairs: cast(sections[SECTION_PAIRS], "pairs")?,
            edges: cast(sections[SECTION_EDGES], "edges")?,
            particles: cast(sections[SECTION_PARTICLES], "particles")?,
            labels: cast(sections[SECTION_LABELS], "labels")?,
            hidden: cast(sections[SECTION_HIDDEN], "hidden")?,
        };
        view.validate_contents()?;
        Ok(view)
    }

    fn validate_contents(&self) -> Result<(), WireError> {
        self.validate_header()?;
        self.validate_patches()?;
        self.validate_points_pairs_edges()?;
        self.validate_particles()
    }

    fn validate_header(&self) -> Result<(), WireError> {
        let h = self.header;
        check_calibration(&h.world_from_camera, &h.workspace)?;
        PerceptionMode::from_code(h.perception)?;
        fail_if(
            !h.min_ess.is_finite() || !h.elapsed_ms.is_finite() || h.table_z.is_infinite(),
            "sampler stats",
            "non-finite number",
        )
    }

    fn validate_patches(&self) -> Result<(), WireError> {
        let n_points = self.points.len();
        for (i, p) in self.patches.iter().enumerate() {
            let floats = [p.centroid, p.normal, p.mean_rgb, p.bbox_min, p.bbox_max];
            let bad = |cond, reason| item_fails_if(cond, "patch", i, reason);
            bad(
                !floats.iter().all(|v| finite3(*v))
                    || !p.hidden_volume.is_finite()
                    || p.hidden_volume < 0.0,
                "non-finite or negative number",
            )?;
            bad(
                !unit_interval(p.redness) || !p.mean_rgb.iter().all(|&c| unit_interval(c)),
                "colour outside [0, 1]",
            )?;
            let end = p.point_start as usize + p.point_count as usize;
            bad(
                p.point_count == 0 || end > n_points,
                "point range empty or out of bounds",
            )?;
            bad(
                p.border_occluded > p.border_total,
                "more occluded border than border",
            )?;
            let mut by_occluders = 0u64;
            for o in &p.occluders {
                if o.is_none() {
                    bad(o.pixels != 0, "an unused occluder slot counts pixels")?;
                    continue;
                }
                bad(
                    o.patch as usize >= self.patches.len() || o.patch as usize == i,
                    "occluder is not another patch",
                )?;
                by_occluders += u64::from(o.pixels);
            }
            bad(
                by_occluders > u64::from(p.border_occluded),
                "occluders account for more than the occluded border",
            )?;
        }
        Ok(())
    }

    fn validate_points_pairs_edges(&self) -> Result<(), WireError> {
        let n_pixels = self.header.width as usize * self.header.height as usize;
        for (i, p) in self.points.iter().enumerate() {
            item_fails_if(
                !finite3(p.xyz) || p.pixel as usize >= n_pixels,
                "point",
                i,
                "non-finite or pixel outside the image",
            )?;
        }
        if let Some(i) = self.pairs.iter().position(|&p| !unit_interval(p)) {
            item_fails_if(true, "pair probability", i, "outside [0, 1]")?;
        }
        let n = self.patches.len();
        for (i, e) in self.edges.iter().enumerate() {
            item_fails_if(
                e.a >= e.b || e.b as usize >= n,
                "edge",
                i,
                "needs a < b < n_patches",
            )?;
        }
        Ok(())
    }

    fn validate_particles(&self) -> Result<(), WireError> {
        let n = self.patches.len();
        let mut weight_sum = 0.0f64;
        for (k, p) in self.particles.iter().enumerate() {
            let bad = |cond, reason| item_fails_if(cond, "particle", k, reason);
            bad(
                !p.weight.is_finite() || p.weight < 0.0,
                "weight not finite and >= 0",
            )?;
            weight_sum += p.weight as f64;
            let nh = p.n_hypotheses as usize;
            bad(
                nh > n || (n > 0 && nh == 0),
                "hypothesis count out of range",
            )?;
            let row = &self.labels[k * n..(k + 1) * n];
            bad(
                row.iter().any(|&l| l as usize >= nh),
                "label >= its hypothesis count",
            )?;
            let end = p.hidden_start as usize + p.n_hidden as usize;
            bad(end > self.hidden.len(), "hidden-object range out of bounds")?;
            for (j, hid) in self.hidden[p.hidden_start as usize..end].iter().enumerate() {
                item_fails_if(
                    hid.behind_hypothesis as usize >= nh
                        || !unit_interval(hid.p_attribute)
                        || !unit_interval(hid.p_exists)
                        || !hid.hidden_volume.is_finite(),
                    "hidden object",
                    p.hidden_start as usize + j,
                    "bad hypothesis or probability",
                )?;
            }
        }
        if !self.particles.is_empty() {
            fail_if(
                (weight_sum - 1.0).abs() > 1e-3,
                "particle weights",
                "do not sum to 1",
            )?;
            fail_if(
                self.header.best_particle as usize >= self.particles.len(),
                "best_particle",
                "out of range",
            )?;
        }
        Ok(())
    }

    /// P(patches i and j are the same object), i != j.
    pub fn pair(&self, i: usize, j: usize) -> f32 {
        self.pairs[pair_index(self.patches.len(), i, j)]
    }

    /// Per-patch hypothesis labels of particle `k`.
    pub fn labels_of(&self, k: usize) -> &'a [u16] {
        let n = self.patches.len();
        &self.labels[k * n..(k + 1) * n]
    }

    pub fn hidden_of(&self, k: usize) -> &'a [HiddenRecord] {
        let p = &self.particles[k];
        &self.hidden[p.hidden_start as usize..p.hidden_start as usize + p.n_hidden as usize]
    }

    pub fn patch_points(&self, i: usize) -> &'a [PatchPoint] {
        let p = &self.patches[i];
        &self.points[p.point_start as usize..(p.point_start + p.point_count) as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 16-byte aligned buffer standing in for shared memory.
    fn aligned(len: usize) -> Vec<u128> {
        vec![0u128; len.div_ceil(16)]
    }

    fn header(counts: &BeliefCounts, sections: [Section; N_SECTIONS]) -> BeliefHeader {
        BeliefHeader {
            best_particle: 0,
            perception: PerceptionMode::Oracle as u8,
            coalesced: 1,
            deadline_missed: 0,
            truncated: 0,
            frame_id: 7,
            capture_ns: 1,
            published_ns: 2,
            samples_drawn: 1,
            min_ess: 0.0,
            elapsed_ms: 0.5,
            width: 4,
            height: 4,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-1.0; 3], [1.0; 3]),
            table_z: 0.0,
            episode: 0,
            step: 0,
            _pad: 0,
            ..counts.header(sections)
        }
    }

    /// Two patches of two points each, one edge, two particles, one hidden object.
    fn write_example() -> (BeliefHeader, Vec<u128>, usize) {
        let counts = BeliefCounts {
            patches: 2,
            points: 4,
            edges: 1,
            particles: 2,
            hidden: 1,
        };
        let (sections, bytes) = counts.layout().expect("within capacity");
        let mut buf = aligned(bytes);
        {
            let payload: &mut [u8] = &mut bytemuck::cast_slice_mut(&mut buf)[..bytes];
            let s = sections_mut(payload, &sections).expect("layout is consistent");
            for (i, p) in s.patches.iter_mut().enumerate() {
                *p = PatchRecord {
                    centroid: [i as f32, 0.0, 0.0],
                    normal: [0.0, 0.0, 1.0],
                    mean_rgb: [0.9, 0.1, 0.1],
                    redness: 1.0,
                    bbox_min: [0.0; 3],
                    bbox_max: [0.1; 3],
                    point_start: 2 * i as u32,
                    point_count: 2,
                    border_total: 10,
                    border_occluded: 2,
                    hidden_volume: 0.0,
                    occluders: [OccluderRecord::NONE; PATCH_OCCLUDERS],
                };
            }
            for (k, p) in s.points.iter_mut().enumerate() {
                *p = PatchPoint {
                    xyz: [0.0, 0.0, 0.0],
                    pixel: k as u32,
                };
            }
            s.pairs[0] = 0.7;
            s.edges[0] = EdgeRecord { a: 0, b: 1 };
            s.particles[0] = ParticleRecord {
                weight: 0.7,
                n_hypotheses: 1,
                n_hidden: 1,
                hidden_start: 0,
            };
            s.particles[1] = ParticleRecord {
                weight: 0.3,
                n_hypotheses: 2,
                n_hidden: 0,
                hidden_start: 1,
            };
            s.labels.copy_from_slice(&[0, 0, 0, 1]);
            s.hidden[0] = HiddenRecord {
                behind_hypothesis: 0,
                _pad: 0,
                p_attribute: 0.5,
                hidden_volume: 1e-4,
                p_exists: 0.3,
            };
        }
        (header(&counts, sections), buf, bytes)
    }

    #[test]
    fn round_trip() {
        let (h, buf, bytes) = write_example();
        let payload = &bytemuck::cast_slice(&buf)[..bytes];
        let view = BeliefView::parse(&h, payload).expect("valid message");
        assert_eq!(view.patches.len(), 2);
        assert_eq!(view.labels_of(1), &[0, 1]);
        assert_eq!(view.hidden_of(0).len(), 1);
        assert!((view.pair(1, 0) - 0.7).abs() < 1e-6);
        assert_eq!(view.patch_points(1)[0].pixel, 2);
    }

    #[test]
    fn the_largest_occluders_are_kept_within_the_occluded_border() {
        let top = OccluderRecord::top(&[(3, 10), (1, 30), (2, 0), (5, 20), (7, 5), (4, 20)], 200);
        let kept: Vec<(u16, u16)> = top.iter().map(|o| (o.patch, o.pixels)).collect();
        assert_eq!(kept, vec![(1, 30), (4, 20), (5, 20), (3, 10)]);
        // Counted twice by a scan (85 pair counts for 17 occluded pixels): scaled down.
        let scaled = OccluderRecord::top(&[(1, 60), (2, 25)], 17);
        assert_eq!(
            scaled[0],
            OccluderRecord {
                patch: 1,
                pixels: 12
            }
        );
        assert_eq!(
            scaled[1],
            OccluderRecord {
                patch: 2,
                pixels: 5
            }
        );
        assert!(scaled[2].is_none() && scaled[3].is_none());
    }

    #[test]
    fn pair_index_is_dense_upper_triangle() {
        let n = 5;
        let mut seen = vec![false; n * (n - 1) / 2];
        for i in 0..n {
            for j in i + 1..n {
                let k = pair_index(n, i, j);
                assert!(!seen[k]);
                seen[k] = true;
                assert_eq!(k, pair_index(n, j, i));
            }
        }
        assert!(seen.iter().all(|&s| s));
    }

    fn expect_err(mutate: impl Fn(&mut BeliefHeader, &mut [u8])) -> WireError {
        let (mut h, mut buf, bytes) = write_example();
        let payload: &mut [u8] = &mut bytemuck::cast_slice_mut(&mut buf)[..bytes];
        mutate(&mut h, payload);
        BeliefView::parse(&h, payload).expect_err("mutation must be caught")
    }

    fn patch_mut(h: &BeliefHeader, payload: &mut [u8], i: usize) -> PatchRecord {
        let s = h.sections[SECTION_PATCHES];
        let recs: &mut [PatchRecord] =
            bytemuck::cast_slice_mut(&mut payload[s.offset as usize..(s.offset + s.len) as usize]);
        recs[i]
    }

    #[test]
    fn rejects_bad_payloads() {
        // Counts that do not match the section lengths.
        assert!(matches!(
            expect_err(|h, _| h.n_patches = 3),
            WireError::Section { .. }
        ));
        // Counts beyond capacity.
        assert!(matches!(
            expect_err(|h, _| h.n_particles = 1_000_000),
            WireError::Capacity { .. }
        ));
        // Section past the payload end.
        assert!(matches!(
            expect_err(|h, _| h.sections[SECTION_HIDDEN].offset = 1 << 20),
            WireError::Section { .. }
        ));
        // Misaligned section.
        assert!(matches!(
            expect_err(|h, _| h.sections[SECTION_PATCHES].offset = 4),
            WireError::Section { .. }
        ));
        // A NaN probability.
        let e = expect_err(|h, p| {
            let s = h.sections[SECTION_PAIRS];
            p[s.offset as usize..s.offset as usize + 4].copy_from_slice(&f32::NAN.to_ne_bytes());
        });
        assert!(matches!(
            e,
            WireError::Item {
                what: "pair probability",
                ..
            }
        ));
        // A label beyond its particle's hypothesis count.
        let e = expect_err(|h, p| {
            let s = h.sections[SECTION_LABELS];
            p[s.offset as usize..s.offset as usize + 2].copy_from_slice(&5u16.to_ne_bytes());
        });
        assert!(matches!(
            e,
            WireError::Item {
                what: "particle",
                ..
            }
        ));
        // A point range out of bounds.
        let e = expect_err(|h, p| {
            let mut rec = patch_mut(h, p, 1);
            rec.point_count = 100;
            let s = h.sections[SECTION_PATCHES];
            let recs: &mut [PatchRecord] =
                bytemuck::cast_slice_mut(&mut p[s.offset as usize..(s.offset + s.len) as usize]);
            recs[1] = rec;
        });
        assert!(matches!(e, WireError::Item { what: "patch", .. }));
        // A patch occluding itself, and occluders that account for more than the occluded
        // border (2 pixels in the example).
        let occluded_by = |occluder: OccluderRecord| {
            expect_err(move |h, p| {
                let mut rec = patch_mut(h, p, 1);
                rec.occluders[0] = occluder;
                let s = h.sections[SECTION_PATCHES];
                let recs: &mut [PatchRecord] = bytemuck::cast_slice_mut(
                    &mut p[s.offset as usize..(s.offset + s.len) as usize],
                );
                recs[1] = rec;
            })
        };
        for bad in [
            OccluderRecord {
                patch: 1,
                pixels: 1,
            },
            OccluderRecord {
                patch: 0,
                pixels: 3,
            },
            OccluderRecord {
                patch: u16::MAX,
                pixels: 1,
            },
        ] {
            assert!(matches!(
                occluded_by(bad),
                WireError::Item { what: "patch", .. }
            ));
        }
        // An edge with a == b.
        let e = expect_err(|h, p| {
            let s = h.sections[SECTION_EDGES];
            p[s.offset as usize + 2..s.offset as usize + 4].copy_from_slice(&0u16.to_ne_bytes());
        });
        assert!(matches!(e, WireError::Item { what: "edge", .. }));
        // Weights that do not sum to one.
        let e = expect_err(|h, p| {
            let s = h.sections[SECTION_PARTICLES];
            p[s.offset as usize..s.offset as usize + 4].copy_from_slice(&0.1f32.to_ne_bytes());
        });
        assert!(matches!(
            e,
            WireError::Field {
                field: "particle weights",
                ..
            }
        ));
        // Best particle out of range.
        assert!(matches!(
            expect_err(|h, _| h.best_particle = 9),
            WireError::Field {
                field: "best_particle",
                ..
            }
        ));
    }
}
