#![no_main]

//! OpenNI `.oni` recordings, header and every frame.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    // Every frame is read: the decoders run only once a frame is asked for.
    if let Ok(mut rec) =
        avatar::io::oni::from_bytes(data.to_vec(), std::path::Path::new("fuzz.oni"))
    {
        use avatar::io::recording::Recording;
        let _ = rec.header();
        while let Some(frame) = rec.next_frame() {
            let _ = frame;
        }
        let _ = rec.warnings();
    }
});
