//! Fuzz target: the op decoder never panics; an op it accepts is valid and round-trips.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| hairbrush_sync::fuzz_checks::op(data));
