//! Unit tests of `liga_ref::common::rng` (src/common/rng.rs).

use liga_ref::common::rng::*;

#[test]
fn same_seed_same_stream_different_seed_different_stream() {
    let a: Vec<u64> = {
        let mut r = SeededRng::new(7);
        (0..4).map(|_| r.next_u64()).collect()
    };
    let b: Vec<u64> = {
        let mut r = SeededRng::new(7);
        (0..4).map(|_| r.next_u64()).collect()
    };
    let c: Vec<u64> = {
        let mut r = SeededRng::new(8);
        (0..4).map(|_| r.next_u64()).collect()
    };
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn uniform_stays_in_range() {
    let mut r = SeededRng::new(1);
    for _ in 0..10_000 {
        let x = r.uniform(-2.0, 3.0);
        assert!((-2.0..3.0).contains(&x));
    }
}

/// The ChaCha20 stream is fixed by its specification; pin the first word for seed 0
/// so that a change of generator (or of key layout) cannot pass unnoticed. Seed 0
/// is the all-zero key; with nonce and counter 0 its keystream is RFC 8439,
/// Appendix A.1, test vector #1, whose first 8 bytes are `76 b8 e0 ad a0 f1 3d 90`.
#[test]
fn first_word_of_seed_zero_is_the_chacha20_zero_key_keystream() {
    let mut r = SeededRng::new(0);
    assert_eq!(
        r.next_u64(),
        u64::from_le_bytes([0x76, 0xb8, 0xe0, 0xad, 0xa0, 0xf1, 0x3d, 0x90])
    );
}
