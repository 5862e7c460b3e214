#![no_main]

//! The Azure Kinect `calibration.json` attachment.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::k4a_mkv::parse_calibration(data);
});
