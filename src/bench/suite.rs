//! The benchmark suite: scenarios x variants x rollouts, in parallel, with reports.

/// The seed of rollout `index` of `scenario` in a suite seeded `suite_seed`. It does not
/// depend on the variant, so every method meets the same planner noise and initial state in
/// rollout `index` (paired comparisons).
pub fn rollout_seed(suite_seed: u64, scenario: &str, index: usize) -> u64 {
    // FNV-1a over the name, then splitmix64 of the mix
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scenario.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut z = h
        ^ suite_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
