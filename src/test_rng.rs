//! A seeded pseudo-random sequence for unit tests (Knuth's MMIX linear congruential
//! generator): the same numbers on every machine, no dependency.

/// The generator's state.
pub(crate) struct Lcg(pub u64);

impl Lcg {
    /// The next number, uniform in [0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}
