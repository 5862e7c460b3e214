#![no_main]

//! Depth PNGs, and colour images (PNG, JPEG) through the same decoder.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = avatar::io::depth::parse_png(data, 1.0);
    let _ = avatar::io::depth::parse_color(data);
});
