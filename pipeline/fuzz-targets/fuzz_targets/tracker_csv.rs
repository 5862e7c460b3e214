#![no_main]

//! The tracker's `poses.csv`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = avatar::io::tracker_csv::parse_poses(text);
    }
});
