//! Fuzz target: the relay's wire-message decoder never panics, and what it accepts re-encodes to the
//! same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| hairbrush_sync::fuzz_checks::message(data));
