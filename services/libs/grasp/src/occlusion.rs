//! Per-hypothesis occlusion from per-patch border occlusion (the model-free occlusion measure
//! of the paper's [52]: the occluded share of an object's image border).

use serde::{Deserialize, Serialize};

use crate::error::GraspError;

/// Border pixel counts of one patch in the image.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PatchBorder {
    /// Border pixels next to something closer to the camera (or the image edge / missing depth).
    pub occluded: u32,
    /// All border pixels of the patch.
    pub total: u32,
}

/// Border pixels two patches share, as already counted in their `PatchBorder`s (sum over both
/// patches). When both patches belong to one hypothesis this border is internal to the object
/// and must not count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SharedBorder {
    pub patches: [u32; 2],
    /// Shared border pixels counted in the two patches' `total`s.
    pub total: u32,
    /// Of those, the ones counted as occluded.
    pub occluded: u32,
}

/// Occluded fraction in [0, 1] of a hypothesis' border: occluded border pixels over all border
/// pixels, summed over its patches, minus borders shared by two of its own patches. A
/// hypothesis without border pixels counts as unoccluded. `members` must be strictly increasing.
pub fn hypothesis_occlusion(
    members: &[u32],
    borders: &[PatchBorder],
    shared: &[SharedBorder],
) -> Result<f32, GraspError> {
    let (mut occluded, mut total) = (0u64, 0u64);
    for (position, &patch) in members.iter().enumerate() {
        if position > 0 && members[position - 1] >= patch {
            return Err(GraspError::UnsortedMembers { position, patch });
        }
        let border = borders
            .get(patch as usize)
            .ok_or(GraspError::PatchOutOfRange {
                position,
                patch,
                patch_count: borders.len(),
            })?;
        occluded += u64::from(border.occluded.min(border.total));
        total += u64::from(border.total);
    }
    for s in shared {
        if members.binary_search(&s.patches[0]).is_ok()
            && members.binary_search(&s.patches[1]).is_ok()
        {
            total = total.saturating_sub(u64::from(s.total));
            occluded = occluded.saturating_sub(u64::from(s.occluded.min(s.total)));
        }
    }
    if total == 0 {
        return Ok(0.0);
    }
    Ok((occluded.min(total) as f64 / total as f64) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_over_patches_and_drops_internal_borders() {
        let borders = [
            PatchBorder {
                occluded: 10,
                total: 40,
            },
            PatchBorder {
                occluded: 30,
                total: 60,
            },
            PatchBorder {
                occluded: 0,
                total: 0,
            },
        ];
        assert_eq!(hypothesis_occlusion(&[0], &borders, &[]).unwrap(), 0.25);
        assert_eq!(hypothesis_occlusion(&[0, 1], &borders, &[]).unwrap(), 0.4);
        // Patches 0 and 1 share 20 border pixels, 16 of which patch 1 counted as occluded
        // (patch 0 is in front of it). Inside one hypothesis they are no border at all.
        let shared = [SharedBorder {
            patches: [0, 1],
            total: 20,
            occluded: 16,
        }];
        assert_eq!(
            hypothesis_occlusion(&[0, 1], &borders, &shared).unwrap(),
            0.3
        );
        assert_eq!(hypothesis_occlusion(&[1], &borders, &shared).unwrap(), 0.5);
        assert_eq!(hypothesis_occlusion(&[2], &borders, &shared).unwrap(), 0.0);
        assert!(matches!(
            hypothesis_occlusion(&[1, 0], &borders, &shared),
            Err(GraspError::UnsortedMembers { .. })
        ));
        assert!(matches!(
            hypothesis_occlusion(&[3], &borders, &shared),
            Err(GraspError::PatchOutOfRange { patch: 3, .. })
        ));
    }
}
