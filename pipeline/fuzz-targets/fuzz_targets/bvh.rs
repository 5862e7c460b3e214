#![no_main]

//! BVH motions.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = avatar::io::bvh::parse(text);
    }
});
