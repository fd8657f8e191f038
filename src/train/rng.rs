//! [`SplitMix64`]: the training run's random numbers (shuffling, augmentation, initialisation),
//! small and fixed so that a seed gives the same run on every machine and crate version. A leaf.
//!
//! Every draw of a run comes from a stream named by what it is for and where it is (the epoch, the
//! position in the epoch): no generator state is carried from step to step, so a resumed run draws
//! exactly what an uninterrupted one would.

/// What a stream of draws is for (mixed into its seed, so that streams never coincide).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// The order of the scans in an epoch.
    Shuffle = 1,
    /// One scan's augmentation.
    Augment = 2,
    /// The weights of a freshly initialised model.
    Init = 3,
}

/// Steele, Lea and Flood's SplitMix64 (the generator `java.util.SplittableRandom` uses).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64(u64);

/// SplitMix64's output function: a bijection of u64 that mixes every bit into every other.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SplitMix64 {
    /// A generator started at `seed`.
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64(seed)
    }

    /// The stream of `purpose` at `(epoch, position)` of the run seeded with `seed`.
    pub fn stream(seed: u64, purpose: Purpose, epoch: u64, position: u64) -> SplitMix64 {
        let s = mix(mix(mix(seed) ^ purpose as u64) ^ epoch);
        SplitMix64(mix(s ^ position))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// True with probability ½.
    pub fn coin(&mut self) -> bool {
        self.next_u64() >> 63 == 1
    }

    /// Uniform in `0..n` (`n > 0`), without modulo bias (Lemire's multiply-and-reject).
    pub fn below(&mut self, n: u64) -> u64 {
        let threshold = n.wrapping_neg() % n;
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            if (m as u64) >= threshold {
                return (m >> 64) as u64;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_published_splitmix64_sequence() {
        // The first outputs of SplitMix64 seeded with 1234567 (Vigna's reference `splitmix64.c`).
        let mut r = SplitMix64::new(1234567);
        assert_eq!(r.next_u64(), 6457827717110365317);
        assert_eq!(r.next_u64(), 3203168211198807973);
        assert_eq!(r.next_u64(), 9817491932198370423);
    }

    #[test]
    fn below_stays_in_range_and_reaches_both_ends() {
        let mut r = SplitMix64::new(7);
        let draws: Vec<u64> = (0..2000).map(|_| r.below(5)).collect();
        assert!(draws.iter().all(|&d| d < 5));
        assert!(draws.contains(&0) && draws.contains(&4));
    }
}
