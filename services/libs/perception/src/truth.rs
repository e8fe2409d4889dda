//! Ground truth against the patches: the instance label each patch mostly covers.

use crate::{NO_PATCH, PerceptionOutput};

/// Ground-truth majority label of each patch: (label, pixels with that label, pixels), from the
/// per-pixel instance `labels` of the frame `out` was computed from.
pub fn patch_majorities(out: &PerceptionOutput, labels: &[u16]) -> Vec<(u16, u32, u32)> {
    let n = out.patches.len();
    let mut pairs: Vec<(u16, u16)> = out
        .patch_of_pixel
        .iter()
        .zip(labels)
        .filter(|(p, _)| **p != NO_PATCH)
        .map(|(&p, &l)| (p, l))
        .collect();
    pairs.sort_unstable();
    let mut result = vec![(0u16, 0u32, 0u32); n];
    let mut i = 0;
    while i < pairs.len() {
        let (p, l) = pairs[i];
        let mut j = i;
        while j < pairs.len() && pairs[j] == (p, l) {
            j += 1;
        }
        let run = (j - i) as u32;
        let r = &mut result[p as usize];
        r.2 += run;
        if run > r.1 {
            r.0 = l;
            r.1 = run;
        }
        i = j;
    }
    result
}
