//! Fuzz target `growing_tiff`: smlm_io::fuzz::growing_tiff on arbitrary bytes (an `Err` is fine, a panic is a bug).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = smlm_io::fuzz::growing_tiff(data);
});
