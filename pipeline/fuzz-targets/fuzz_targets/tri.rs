#![no_main]

//! `.tri` rigged models.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::tri::parse(data);
});
