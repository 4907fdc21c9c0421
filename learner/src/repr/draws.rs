//! The random draws of the encoder + model step, shared by its two implementations (burn's
//! autodiff reference in [`super::encoder`] and [`super::acr`], and the plain-Rust
//! [`super::fast`]): both take the same dropout masks and the same pairing from the same
//! source in the same order, so they compute the same step.

use rand::{Rng, RngCore};

/// The inverted-dropout mask of `n` elements (row-major), or `None` when `p ≤ 0` (nothing is
/// drawn then). Both step implementations draw their masks here, in the same order.
pub(crate) fn dropout_mask(n: usize, p: f64, rng: &mut dyn RngCore) -> Option<Vec<f32>> {
    let mut mask = vec![0.0; n];
    dropout_mask_into(&mut mask, p, rng).then_some(mask)
}

/// [`dropout_mask`] into `mask` (every element written); `false`, with nothing drawn or
/// written, when `p ≤ 0`. Each element is a 16-bit draw kept below `(1 − p)·2¹⁶` and scaled
/// by `1/(1 − p)`; the draws are the bytes of `⌈n/4⌉` 64-bit words of `rng`, fetched
/// with `fill_bytes` a block at a time.
pub(crate) fn dropout_mask_into(mask: &mut [f32], p: f64, rng: &mut dyn RngCore) -> bool {
    if p <= 0.0 {
        return false;
    }
    let threshold = ((1.0 - p) * 65536.0).round().clamp(1.0, 65536.0) as u32;
    let scale = 65536.0 / threshold as f32;
    const BLOCK: usize = 512; // draws per fill: 1 KiB of random bytes
    let mut bytes = [0u8; 2 * BLOCK];
    for out in mask.chunks_mut(BLOCK) {
        // Whole 64-bit words: four draws each, the unused ones of the last word dropped.
        let len = out.len().div_ceil(4) * 8;
        rng.fill_bytes(&mut bytes[..len]);
        for (m, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
            let u = u32::from(u16::from_le_bytes([b[0], b[1]]));
            *m = if u < threshold { scale } else { 0.0 };
        }
    }
    true
}

/// A uniformly random cyclic permutation (Sattolo's algorithm): `perm[r] ≠ r` for every row.
pub(crate) fn cyclic_permutation(n: usize, rng: &mut dyn RngCore) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..i);
        perm.swap(i, j);
    }
    perm
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The mask's draws are the 16-bit quarters of `⌈n/4⌉` successive `next_u64` words (low
    /// quarter first), whatever the block size of the fills, and no more is drawn.
    #[test]
    fn dropout_mask_draws_whole_words_in_order() {
        for n in [1, 3, 4, 5, 511, 512, 513, 2047, 2049] {
            let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64);
            let mut b = a.clone();
            let mut mask = vec![f32::NAN; n];
            assert!(dropout_mask_into(&mut mask, 0.3, &mut a));
            let threshold = (0.7f64 * 65536.0).round() as u32;
            let scale = 65536.0 / threshold as f32;
            let expected: Vec<f32> = (0..n.div_ceil(4))
                .flat_map(|_| {
                    let w = b.next_u64();
                    (0..4).map(move |j| u32::from((w >> (16 * j)) as u16))
                })
                .take(n)
                .map(|u| if u < threshold { scale } else { 0.0 })
                .collect();
            assert_eq!(mask, expected, "n = {n}");
            assert_eq!(
                a.next_u64(),
                b.next_u64(),
                "n = {n}: the stream ends in the same place"
            );
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut untouched = vec![7.0; 5];
        assert!(!dropout_mask_into(&mut untouched, 0.0, &mut rng));
        assert_eq!(untouched, vec![7.0; 5]);
        assert_eq!(
            rng.next_u64(),
            rand_chacha::ChaCha8Rng::seed_from_u64(1).next_u64()
        );
    }

    #[test]
    fn the_cyclic_permutation_moves_every_row() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for n in [2, 3, 10, 101] {
            let perm = cyclic_permutation(n, &mut rng);
            let mut sorted = perm.clone();
            sorted.sort_unstable();
            assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "a permutation of 0..{n}");
            assert!(perm.iter().enumerate().all(|(r, &p)| p != r), "no fixed row: {perm:?}");
            // One cycle through all rows (Sattolo): following it from 0 visits every row.
            let (mut at, mut seen) = (0, 1);
            while perm[at] != 0 {
                at = perm[at];
                seen += 1;
            }
            assert_eq!(seen, n, "one cycle of length {n}");
        }
    }
}
