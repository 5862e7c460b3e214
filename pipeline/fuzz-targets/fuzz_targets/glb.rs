#![no_main]

//! glTF binary models.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::glb::parse(data);
});
