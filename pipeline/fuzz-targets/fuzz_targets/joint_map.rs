#![no_main]

//! Robot joint maps (TOML).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = avatar::io::joint_map::JointMap::parse(text, "fuzz.toml");
    }
});
