//! Fuzz target `checkpoint`: smlm_io::fuzz::checkpoint on arbitrary bytes (an `Err` is fine, a panic is a bug).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = smlm_io::fuzz::checkpoint(data);
});
