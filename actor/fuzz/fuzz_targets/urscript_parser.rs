//! Fuzz target: arbitrary text through the URScript scanner and parser. A malformed
//! program must be an error naming a line and column, never a panic or a stack overflow.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    actor::robot::urscript::exercise(data);
});
