#![no_main]

//! PLY meshes (ASCII and binary).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::ply::parse(data);
});
