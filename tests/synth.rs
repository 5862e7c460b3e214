//! Synthetic data: sensor noise, the simulated detector, scans and sequences.

use avatar::geom::Intrinsics;
use avatar::io::depth::DepthFrame;
use avatar::synth::noise::SensorNoise;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn noise_sigma_at_1_2_3_m_matches_the_formula_within_10_percent() {
    let k = Intrinsics::DEFAULT;
    let noise = SensorNoise::default();
    for z_m in [1.0f32, 2.0, 3.0] {
        let z = z_m * 1000.0;
        let mut d = DepthFrame::new(640, 480, vec![z; 640 * 480]).unwrap();
        noise.apply(&mut d, &k, &mut ChaCha8Rng::seed_from_u64(7));
        let vals: Vec<f64> =
            d.mm.iter()
                .filter(|v| **v > 0.0)
                .map(|v| *v as f64 - z as f64)
                .collect();
        assert!(
            vals.len() > 300_000,
            "a fronto-parallel plane loses few readings"
        );
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        let want = 1.2 + 1.9 * (z_m as f64 - 0.4).powi(2);
        assert!(
            (sd / want - 1.0).abs() < 0.10,
            "{z_m} m: sigma {sd:.3} mm vs {want:.3}"
        );
        assert!(mean.abs() < 0.1, "unbiased: {mean}");
        assert!(d.mm.iter().all(|v| v.fract() == 0.0), "1 mm quantisation");
    }
}

#[test]
fn noise_drops_readings_at_depth_edges_and_grazing_angles() {
    let k = Intrinsics::DEFAULT;
    let noise = SensorNoise::default();
    // Left half at 2 m, right half at 3 m: the seam is a depth edge.
    let mut mm = vec![0.0f32; 640 * 480];
    for v in 0..480 {
        for u in 0..640 {
            mm[v * 640 + u] = if u < 320 { 2000.0 } else { 3000.0 };
        }
    }
    let mut d = DepthFrame::new(640, 480, mm).unwrap();
    noise.apply(&mut d, &k, &mut ChaCha8Rng::seed_from_u64(1));
    let seam_missing = (0..480).filter(|&v| d.mm[v * 640 + 319] == 0.0).count();
    let inner_missing = (0..480).filter(|&v| d.mm[v * 640 + 100] == 0.0).count();
    assert!(
        seam_missing > 150 && seam_missing < 330,
        "{seam_missing} of 480 seam pixels missing"
    );
    assert_eq!(inner_missing, 0);
    // A plane whose normal is 85 degrees off the optical axis at 2 m: near the image's middle
    // row the rays graze it and the sensor loses it; further down it faces the camera more.
    let (a, dist) = (85f32.to_radians(), 2000.0f32);
    let mut mm = vec![0.0f32; 640 * 480];
    for v in 0..480 {
        for u in 0..640 {
            let y = (v as f32 - k.cy as f32) / k.fy as f32;
            let den = a.sin() * y + a.cos();
            let z = dist * a.cos() / den;
            if den > 0.0 && z < 8000.0 {
                mm[v * 640 + u] = z;
            }
        }
    }
    let mut d = DepthFrame::new(640, 480, mm.clone()).unwrap();
    noise.apply(&mut d, &k, &mut ChaCha8Rng::seed_from_u64(1));
    let kept = |rows: std::ops::Range<usize>| {
        let total = rows
            .clone()
            .flat_map(|v| (0..640).map(move |u| v * 640 + u))
            .filter(|&i| mm[i] > 0.0)
            .count();
        let valid = rows
            .flat_map(|v| (0..640).map(move |u| v * 640 + u))
            .filter(|&i| d.mm[i] > 0.0)
            .count();
        valid as f32 / total.max(1) as f32
    };
    assert!(
        kept(240..250) < 0.05,
        "grazing rows kept {}",
        kept(240..250)
    );
    assert!(kept(420..430) > 0.95, "facing rows kept {}", kept(420..430));
}
