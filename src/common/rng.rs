//! A seeded, portable random generator for every generated case.
//!
//! The stream is ChaCha20 (RFC 8439 block function, as implemented by `rand_chacha`)
//! keyed by the 64-bit seed written little-endian into the first 8 of 32 key bytes, the
//! other 24 bytes zero. Floats are made here, not by a distribution library, so the
//! mapping from bits to numbers is fixed by this file alone:
//!
//! * `uniform01()` = `(next_u64() >> 11) · 2⁻⁵³`, a multiple of 2⁻⁵³ in `[0, 1)`;
//! * `uniform(lo, hi)` = `lo + (hi − lo) · uniform01()`;
//! * `below(n)` = `next_u64() % n` (the modulo bias is irrelevant for test inputs and
//!   keeps the rule obvious).
//!
//! No transcendental function is used, so the same seed gives the same bits on every
//! platform. See `spec/conventions.md`, "Determinism".

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// The generator used by every case function and every randomized test.
pub struct SeededRng {
    inner: ChaCha20Rng,
}

impl SeededRng {
    /// A generator whose whole stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        SeededRng {
            inner: ChaCha20Rng::from_seed(key),
        }
    }

    /// The next 64 raw bits.
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// A multiple of 2⁻⁵³ in `[0, 1)`.
    pub fn uniform01(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A number in `[lo, hi)` (for `lo < hi`).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform01()
    }

    /// An integer in `[0, n)`; `n` must be positive.
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "below(0) has no value");
        self.next_u64() % n
    }

    /// A vector of `len` numbers drawn from `uniform(lo, hi)`, in index order.
    pub fn uniform_vec(&mut self, len: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..len).map(|_| self.uniform(lo, hi)).collect()
    }

    /// A vector of `len` numbers on the grid `k / 2^bits` in `[lo, hi)`: inputs that are
    /// exactly representable with few significant bits, so that sums of a few products
    /// of them are exact in f64.
    pub fn dyadic_vec(&mut self, len: usize, lo: f64, hi: f64, bits: u32) -> Vec<f64> {
        let scale = (1u64 << bits) as f64;
        (0..len)
            .map(|_| (self.uniform(lo, hi) * scale).floor() / scale)
            .collect()
    }
}
