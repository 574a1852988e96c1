//! Fuzz target: strict change parsing and applying arbitrary bytes to a session document never
//! panic (errors only).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| hairbrush_sync::fuzz_checks::changes(data));
