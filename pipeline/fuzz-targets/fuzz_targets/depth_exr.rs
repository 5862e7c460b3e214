#![no_main]

//! f32 depth EXRs.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::depth::parse_exr(data);
});
