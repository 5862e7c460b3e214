#![no_main]

//! The 13-joint CSV and `joint;x;y;z` files.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = avatar::io::ground_truth::parse(text);
        let _ = avatar::io::ground_truth::parse_named_joints(text);
    }
});
