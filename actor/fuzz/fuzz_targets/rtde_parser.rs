//! Fuzz target: arbitrary bytes through every RTDE decoder (requests, replies, recipes
//! and the stream framer). Decoders must return errors, never panic, and whatever they
//! accept must re-encode to the same bytes (`exercise` asserts it).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    actor::robot::rtde::exercise(data);
});
