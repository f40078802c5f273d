//! FNV-1a, the one 64-bit hash of names and bytes (iceoryx2 prefixes, config and sweep
//! digests, the weights log's record sums).

/// FNV-1a, 64 bit.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}
