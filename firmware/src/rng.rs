//! The firmware's pseudo-random generator: Marsaglia's xorshift64
//! (shifts 13, 7, 17), small enough for an FPGA to mirror bit for bit.
//!
//! The state is one nonzero `u64`; each step is three shift-xor pairs. The
//! period is `2^64 - 1`. [`RngCore::next_u32`] returns the upper half of a
//! step (the low bits of xorshift are its weakest), [`RngCore::next_u64`] the
//! whole step. [`SeedableRng::seed_from_u64`] uses the seed as the state
//! (zero replaced by [`Xorshift64::ZERO_SEED_STATE`]), unlike the trait's
//! default, so that a hardware mirror needs no seed expander.

use rand_core::{impls, Error as RandError, RngCore, SeedableRng};

/// xorshift64 generator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Xorshift64 {
    state: u64,
}

impl Xorshift64 {
    /// The state used when the seed is 0 (a fixed point of xorshift).
    pub const ZERO_SEED_STATE: u64 = 0x9e37_79b9_7f4a_7c15;

    /// A generator whose state is `seed` (or [`Self::ZERO_SEED_STATE`]).
    ///
    /// # Work bound
    /// Constant.
    pub const fn new(seed: u64) -> Self {
        Xorshift64 {
            state: if seed == 0 {
                Self::ZERO_SEED_STATE
            } else {
                seed
            },
        }
    }

    /// The current state (for mirroring and snapshots).
    ///
    /// # Work bound
    /// Constant.
    pub const fn state(&self) -> u64 {
        self.state
    }

    /// One step: the new state.
    ///
    /// # Work bound
    /// Three shifts and three xors.
    pub fn step(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.state = x;
        x
    }
}

impl RngCore for Xorshift64 {
    fn next_u32(&mut self) -> u32 {
        (self.step() >> 32) as u32
    }
    fn next_u64(&mut self) -> u64 {
        self.step()
    }
    fn fill_bytes(&mut self, dest: &mut [u8]) {
        impls::fill_bytes_via_next(self, dest);
    }
    fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), RandError> {
        self.fill_bytes(dest);
        Ok(())
    }
}

impl SeedableRng for Xorshift64 {
    type Seed = [u8; 8];
    fn from_seed(seed: [u8; 8]) -> Self {
        Xorshift64::new(u64::from_le_bytes(seed))
    }
    fn seed_from_u64(state: u64) -> Self {
        Xorshift64::new(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_published_recurrence() {
        // Reference values computed from x ^= x << 13; x ^= x >> 7; x ^= x << 17.
        let mut r = Xorshift64::new(1);
        let mut x: u64 = 1;
        for _ in 0..1000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            assert_eq!(r.next_u64(), x);
        }
        assert_eq!(Xorshift64::new(1).step(), 0x4082_2041);
        assert_eq!(
            Xorshift64::seed_from_u64(0),
            Xorshift64::new(Xorshift64::ZERO_SEED_STATE)
        );
        assert_eq!(
            Xorshift64::from_seed(5u64.to_le_bytes()),
            Xorshift64::new(5)
        );
    }

    #[test]
    fn upper_halves_look_uniform() {
        let mut r = Xorshift64::new(0x5eed);
        let mut buckets = [0u32; 16];
        let n = 160_000;
        for _ in 0..n {
            buckets[(r.next_u32() >> 28) as usize] += 1;
        }
        for b in buckets {
            assert!((b as i64 - 10_000).abs() < 400, "{buckets:?}");
        }
        let mut bytes = [0u8; 13];
        r.fill_bytes(&mut bytes);
        assert!(bytes.iter().any(|&b| b != 0));
    }
}
