//! Synthetic data with exact ground truth: scans of the built-in bodies and RGBD sequences of them
//! moving, through a Kinect-like sensor and a simulated 2D detector.

pub mod detector;
pub mod live;
pub mod scan;
pub mod scene;
pub mod seq;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A generator for one stream (view, frame, purpose) of a seeded run: independent of how the
/// work is split over threads, so the same seed gives byte-identical output.
pub fn stream_rng(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    // SplitMix64 of the three, so neighbouring streams are unrelated.
    let mut z = seed
        .wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(index.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ChaCha8Rng::seed_from_u64(z ^ (z >> 31))
}

/// The person a synthetic recording films: a preset (M1, F1, M2, F2), P or P:<preset>, a
/// MakeHuman body, or any rigged model file the tool reads.
pub fn person_model(spec: &str) -> anyhow::Result<crate::body::Model> {
    let is_builtin = crate::body::builtin::Preset::parse(spec).is_some()
        || spec.eq_ignore_ascii_case("P")
        || spec.to_ascii_uppercase().starts_with("P:");
    let model = if is_builtin {
        crate::models::load_spec(&format!("builtin:{spec}"))?
    } else {
        crate::models::load_spec(spec)?
    };
    if model.rig.is_none() {
        anyhow::bail!("{spec}: the person's model has no skeleton and skin weights");
    }
    Ok(model)
}
