//! The scene's patch cloud: one flat point array and per-patch index ranges. A hypothesis is a
//! strictly increasing slice of patch indices into it, so nothing is copied per hypothesis.

use std::ops::Range;

use crate::error::GraspError;

/// Borrowed view of all patches of one frame (world frame, metres, z up).
#[derive(Debug, Clone, Copy)]
pub struct PatchCloud<'a> {
    points: &'a [[f32; 3]],
    ranges: &'a [Range<u32>],
}

impl<'a> PatchCloud<'a> {
    /// Checks that every range lies inside `points` (ranges may overlap or be empty).
    pub fn new(points: &'a [[f32; 3]], ranges: &'a [Range<u32>]) -> Result<Self, GraspError> {
        for (patch, range) in ranges.iter().enumerate() {
            if range.start > range.end || range.end as usize > points.len() {
                return Err(GraspError::PatchRangeOutOfBounds {
                    patch,
                    start: range.start,
                    end: range.end,
                    point_count: points.len(),
                });
            }
        }
        Ok(Self { points, ranges })
    }

    pub fn patch_count(&self) -> usize {
        self.ranges.len()
    }

    pub fn points(&self) -> &'a [[f32; 3]] {
        self.points
    }

    /// The points of one patch; `None` if the index is out of range.
    pub fn patch(&self, patch: u32) -> Option<&'a [[f32; 3]]> {
        let range = self.ranges.get(patch as usize)?;
        // In bounds: checked in `new`.
        self.points.get(range.start as usize..range.end as usize)
    }

    /// Checks that `members` is a non-empty, strictly increasing list of valid patch indices.
    pub fn validate_members(&self, members: &[u32]) -> Result<(), GraspError> {
        if members.is_empty() {
            return Err(GraspError::EmptyHypothesis);
        }
        for (position, &patch) in members.iter().enumerate() {
            if patch as usize >= self.ranges.len() {
                return Err(GraspError::PatchOutOfRange {
                    position,
                    patch,
                    patch_count: self.ranges.len(),
                });
            }
            if position > 0 && members[position - 1] >= patch {
                return Err(GraspError::UnsortedMembers { position, patch });
            }
        }
        Ok(())
    }

    /// All points of a hypothesis, patch by patch. Call `validate_members` first; invalid
    /// indices are skipped here rather than panicking.
    pub fn hypothesis_points(&self, members: &'a [u32]) -> impl Iterator<Item = &'a [f32; 3]> + 'a {
        let cloud = *self;
        members
            .iter()
            .filter_map(move |&patch| cloud.patch(patch))
            .flatten()
    }
}

pub(crate) fn is_finite_point(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_members_are_validated() {
        let points = [[0.0f32; 3]; 4];
        let bad = [0..2, 2..5];
        assert!(matches!(
            PatchCloud::new(&points, &bad),
            Err(GraspError::PatchRangeOutOfBounds { patch: 1, .. })
        ));
        let ranges = [0..2, 2..4, 4..4];
        let cloud = PatchCloud::new(&points, &ranges).unwrap();
        assert_eq!(
            cloud.validate_members(&[]),
            Err(GraspError::EmptyHypothesis)
        );
        assert!(matches!(
            cloud.validate_members(&[0, 3]),
            Err(GraspError::PatchOutOfRange {
                position: 1,
                patch: 3,
                ..
            })
        ));
        assert!(matches!(
            cloud.validate_members(&[1, 1]),
            Err(GraspError::UnsortedMembers { position: 1, .. })
        ));
        cloud.validate_members(&[0, 2]).unwrap();
        assert_eq!(cloud.hypothesis_points(&[0, 1]).count(), 4);
        assert_eq!(cloud.hypothesis_points(&[2]).count(), 0);
    }
}
