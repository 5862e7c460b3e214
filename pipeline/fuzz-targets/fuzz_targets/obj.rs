#![no_main]

//! Wavefront OBJ meshes, whole and by group.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::obj::parse(data);
    let _ = avatar::io::obj::parse_groups(data);
});
