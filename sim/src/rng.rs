//! Portable, seeded random streams.
//!
//! Every random draw in h2r comes from a ChaCha8 stream whose 256-bit seed is derived from a
//! domain label and integers (preset, scene id, object index, ...). The derivation is a fixed
//! integer hash, so the same inputs give the same stream on every platform and version of
//! Rust; a stream never depends on how many draws another stream made.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(FNV_OFFSET, |h, b| (h ^ u64::from(*b)).wrapping_mul(FNV_PRIME))
}

/// SplitMix64's finaliser: a bijective mixer with good avalanche.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A random stream for `domain` (what the draws are for) and `parts` (which instance).
pub fn stream(domain: &str, parts: &[u64]) -> ChaCha8Rng {
    let mut h = fnv1a(domain.as_bytes());
    for &p in parts {
        h = mix(h ^ mix(p.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    }
    let mut seed = [0u8; 32];
    for (i, chunk) in seed.chunks_exact_mut(8).enumerate() {
        h = mix(h.wrapping_add(i as u64 + 1));
        chunk.copy_from_slice(&h.to_le_bytes());
    }
    ChaCha8Rng::from_seed(seed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream("scene", &[1, 2]).random();
        let b: u64 = stream("scene", &[1, 2]).random();
        let c: u64 = stream("scene", &[2, 1]).random();
        let d: u64 = stream("object", &[1, 2]).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
    }

    #[test]
    fn stream_values_are_pinned() {
        // Guards the derivation itself: changing it silently changes every dataset.
        let v: u64 = stream("h2r", &[0]).random();
        assert_eq!(v, 9_613_703_673_006_041_143);
    }
}
