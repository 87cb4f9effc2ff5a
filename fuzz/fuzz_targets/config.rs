//! Fuzz target: see `beltrami_fuzz::config` (fuzz/src/lib.rs) for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    beltrami_fuzz::config(data);
});
