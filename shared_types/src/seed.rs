//! Seeds derived from several numbers, so that each stream of randomness (the camera noise of a
//! scene's frame, the physics of a scene's step) is a pure function of what identifies it and
//! never of the clock or of how many draws came before.

/// One seed from `parts`, order-sensitive: each part is folded in with SplitMix64's finaliser,
/// so nearby inputs (steps 3 and 4 of scene 17) give unrelated seeds.
pub fn mix(parts: &[u64]) -> u64 {
    parts.iter().fold(0x6a09_e667_f3bc_c909, |acc, &part| {
        finalise(acc ^ finalise(part.wrapping_add(0x9e37_79b9_7f4a_7c15)))
    })
}

/// SplitMix64's output function (Steele, Lea and Flood, 2014).
fn finalise(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::mix;

    #[test]
    fn the_seed_depends_on_every_part_and_its_place() {
        let base = mix(&[7, 1_000_003, 2]);
        assert_eq!(base, mix(&[7, 1_000_003, 2]));
        assert_ne!(base, mix(&[7, 1_000_003, 3]));
        assert_ne!(base, mix(&[8, 1_000_003, 2]));
        assert_ne!(mix(&[1, 2]), mix(&[2, 1]));
        assert_ne!(mix(&[0]), mix(&[0, 0]));
    }

    #[test]
    fn nearby_inputs_give_unrelated_seeds() {
        // Consecutive steps differ in about half their bits.
        for step in 0..64u64 {
            let d = (mix(&[5, step]) ^ mix(&[5, step + 1])).count_ones();
            assert!((16..=48).contains(&d), "step {step}: {d} bits differ");
        }
    }
}
