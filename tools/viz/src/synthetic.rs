//! A belief made of pixel rectangles: one patch per rectangle, compositions given as labels.
//! It lets the drawing functions be shown and tested without a perception run.

use bytemuck::Zeroable;
use jumble_types::belief::{BeliefHeader, BeliefView, ParticleRecord, PatchPoint, PatchRecord};

/// A pixel rectangle (u0, v0, u1, v1), half-open.
pub type Rect = (u32, u32, u32, u32);

/// The owned storage behind a [`BeliefView`]; the fields are public so that a test can
/// corrupt them on purpose.
pub struct RectBelief {
    pub header: BeliefHeader,
    pub patches: Vec<PatchRecord>,
    pub points: Vec<PatchPoint>,
    pub particles: Vec<ParticleRecord>,
    pub labels: Vec<u16>,
}

impl RectBelief {
    /// A `width` x `height` belief with a patch per rectangle (its points carry their pixel
    /// index) and one equally weighted particle per composition (the hypothesis of each
    /// patch). The best particle is the first.
    pub fn new(width: u32, height: u32, rects: &[Rect], compositions: &[&[u16]]) -> Self {
        let mut header = BeliefHeader::zeroed();
        header.width = width;
        header.height = height;
        let mut patches = Vec::new();
        let mut points = Vec::new();
        for &(u0, v0, u1, v1) in rects {
            let start = points.len() as u32;
            for v in v0..v1 {
                for u in u0..u1 {
                    points.push(PatchPoint {
                        xyz: [0.0; 3],
                        pixel: v * width + u,
                    });
                }
            }
            let mut p = PatchRecord::zeroed();
            p.point_start = start;
            p.point_count = points.len() as u32 - start;
            patches.push(p);
        }
        let particles = compositions
            .iter()
            .map(|labels| ParticleRecord {
                weight: 1.0 / compositions.len() as f32,
                n_hypotheses: labels.iter().max().map_or(0, |m| m + 1),
                n_hidden: 0,
                hidden_start: 0,
            })
            .collect();
        let labels = compositions
            .iter()
            .flat_map(|l| l.iter().copied())
            .collect();
        RectBelief {
            header,
            patches,
            points,
            particles,
            labels,
        }
    }

    pub fn view(&self) -> BeliefView<'_> {
        BeliefView {
            header: &self.header,
            patches: &self.patches,
            points: &self.points,
            pairs: &[],
            edges: &[],
            particles: &self.particles,
            labels: &self.labels,
            hidden: &[],
        }
    }
}
