//! Synthetic data: sensor noise, the simulated detector, scans and sequences.

use avatar::geom::Intrinsics;
use avatar::geom::SensorNoise;
use avatar::io::depth::DepthFrame;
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

mod scenes {
    use avatar::geom::Calibration;
    use avatar::io;
    use avatar::mesh::{closest::TriangleIndex, distance::summary};
    use avatar::synth::scan::{ScanOptions, write_scan};
    use avatar::synth::scene::CameraPlacement;
    use avatar::synth::seq::{MotionSource, SeqOptions, motion_poses, write_sequence};
    use nalgebra::{Point3, Rotation3, Vector3};
    use std::path::Path;

    fn no_progress(_: usize, _: usize) {}

    /// View k's clean depth, turned back by k x 90 degrees about the person's vertical axis,
    /// lies on view 0's true surface.
    #[test]
    fn scan_views_turned_back_overlay_view0_ground_truth_within_2mm() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        let model = avatar::models::by_name("F1").unwrap();
        let calib = Calibration::default();
        let opts = ScanOptions {
            frames_per_view: 1,
            clean: true,
            ..ScanOptions::default()
        };
        let report = write_scan(&model, &out, &calib, &opts, &no_progress).unwrap();
        let cam = CameraPlacement {
            height_mm: opts.camera_height_mm,
            distance_mm: report.distance_mm,
            pitch_deg: report.pitch_deg,
        };
        let c_from_w = cam.camera_from_world().to_homogeneous();
        let w_from_c = cam.camera_from_world().inverse().to_homogeneous();
        let gt = io::ply::read(&out.join("groundTruth.ply")).unwrap();
        let index = TriangleIndex::of_mesh(&gt);
        let k = calib.intrinsics;
        for view in 0..4 {
            let depth =
                io::depth::read(&out.join(format!("view{view}/depth/000000.png")), 1.0).unwrap();
            let turn_back = Rotation3::from_axis_angle(
                &Vector3::y_axis(),
                -(view as f32) * std::f32::consts::FRAC_PI_2,
            )
            .to_homogeneous();
            let to_view0 = c_from_w * turn_back * w_from_c;
            let mut pts = Vec::new();
            for v in 0..k.height {
                for u in 0..k.width {
                    let z = depth.at(u, v);
                    if z <= 0.0 {
                        continue;
                    }
                    let p = k.backproject(u as f32, v as f32, z);
                    let w = w_from_c.transform_point(&p);
                    // The person: above the floor, in front of the wall, near the turn axis.
                    if w.y > 15.0 && w.z > -1000.0 && w.x.abs() < 1100.0 && w.z.abs() < 1000.0 {
                        pts.push(to_view0.transform_point(&p));
                    }
                }
            }
            assert!(
                pts.len() > 10_000,
                "view {view}: {} person pixels",
                pts.len()
            );
            let (mean, p95) = summary(index.distances(&pts));
            // The depth PNG rounds to whole millimetres: 0.25 mm of the error is quantisation.
            assert!(
                mean < 2.0,
                "view {view}: mean {mean:.3} mm, p95 {p95:.3} mm"
            );
        }
    }

    fn joint_depth_check(
        depth: &io::depth::DepthFrame,
        k: &avatar::geom::Intrinsics,
        joint: &Point3<f32>,
    ) -> bool {
        let Some(px) = k.project(joint) else {
            return false;
        };
        let z = depth.at(px.x.round() as u32, px.y.round() as u32);
        // On the body (not the room behind) and at most 15 cm in front of the joint.
        z > 0.0 && joint.z - z > 0.0 && joint.z - z <= 150.0
    }

    #[test]
    fn scan_joints_project_inside_the_body_at_most_15cm_behind_its_surface() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("scan");
        for person in ["M1", "F2", "P"] {
            let model = avatar::models::by_name(person).unwrap();
            let opts = ScanOptions {
                frames_per_view: 1,
                clean: true,
                overwrite: true,
                ..ScanOptions::default()
            };
            write_scan(&model, &out, &Calibration::default(), &opts, &no_progress).unwrap();
            let depth = io::depth::read(&out.join("view0/depth/000000.png"), 1.0).unwrap();
            let joints =
                io::ground_truth::read_named_joints(&out.join("groundTruthJoints.csv")).unwrap();
            assert_eq!(joints.len(), 13);
            for (name, p) in &joints {
                assert!(
                    joint_depth_check(&depth, &Calibration::default().intrinsics, p),
                    "{person} {name} at {p}"
                );
            }
        }
    }

    fn walk(dir: &Path, seed: u64, frames: usize) -> avatar::synth::seq::SeqReport {
        let model = avatar::models::by_name("M2").unwrap();
        let opts = SeqOptions {
            frames: Some(frames),
            seed,
            overwrite: true,
            ..SeqOptions::default()
        };
        let (motion, _) =
            motion_poses(&model, &MotionSource::parse("walk").unwrap(), &opts).unwrap();
        write_sequence(
            &model,
            &motion,
            dir,
            &Calibration::default(),
            &opts,
            &no_progress,
        )
        .unwrap()
    }

    #[test]
    fn sequence_joints_lie_inside_the_rendered_body() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("seq");
        let model = avatar::models::by_name("F1").unwrap();
        let opts = SeqOptions {
            frames: Some(40),
            clean: true,
            ..SeqOptions::default()
        };
        let (motion, _) =
            motion_poses(&model, &MotionSource::parse("jumping-jack").unwrap(), &opts).unwrap();
        let report = write_sequence(
            &model,
            &motion,
            &out,
            &Calibration::default(),
            &opts,
            &no_progress,
        )
        .unwrap();
        assert!(
            report.distance_range_mm.0 > 2500.0 && report.distance_range_mm.1 < 3500.0,
            "{:?}",
            report.distance_range_mm
        );
        let seq = io::sequence::Sequence::open(&out).unwrap();
        let k = seq.calibration().intrinsics;
        let (mut ok, mut all) = (0, 0);
        for f in seq.frames() {
            let f = f.unwrap();
            for p in f.ground_truth.unwrap().iter().flatten() {
                all += 1;
                ok += joint_depth_check(&f.depth, &k, p) as usize;
            }
        }
        // Arms may pass in front of the body; nearly every joint is seen through its own limb.
        assert!(ok as f32 >= 0.97 * all as f32, "{ok} of {all}");
    }

    #[test]
    fn the_same_seed_gives_byte_identical_output() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, c) = (
            dir.path().join("a"),
            dir.path().join("b"),
            dir.path().join("c"),
        );
        walk(&a, 5, 6);
        walk(&b, 5, 6);
        walk(&c, 6, 6);
        let files = |d: &Path| {
            let mut v: Vec<_> = walkdir(d)
                .into_iter()
                .map(|p| {
                    (
                        p.strip_prefix(d).unwrap().to_path_buf(),
                        std::fs::read(&p).unwrap(),
                    )
                })
                .collect();
            v.sort();
            v
        };
        let (fa, fb, fc) = (files(&a), files(&b), files(&c));
        assert!(fa.len() > 20, "{}", fa.len());
        assert!(fa == fb, "same seed, different bytes");
        assert!(fa != fc, "a different seed changes the noise");
        // Every file the generator writes is one `avatar info` understands.
        for (rel, _) in &fa {
            let p = a.join(rel);
            if let Err(e) = avatar::cli::info::describe(&p) {
                panic!("info cannot read {}: {e:#}", p.display());
            }
        }
        avatar::cli::info::describe(&a).unwrap();
    }

    fn walkdir(d: &Path) -> Vec<std::path::PathBuf> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walkdir(&p))
            } else {
                out.push(p)
            }
        }
        out
    }

    /// An unregistered sensor (colour through its own distorted camera beside the depth
    /// camera): the colour image and its detections are that camera's, `color.calib` says so,
    /// and carrying the detections through both calibrations lands them on the depth pixels of
    /// the joints, where the image-size ratio alone misses by pixels.
    #[test]
    fn an_unregistered_sensor_films_colour_through_its_own_camera() {
        use avatar::geom::registration::ColorToDepth;
        use avatar::io::sequence::Sequence;
        use avatar::synth::detector::DetectorModel;
        use avatar::synth::scene::unregistered_color_camera;
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("unreg");
        let model = avatar::models::by_name("M1").unwrap();
        let opts = SeqOptions {
            frames: Some(3),
            clean: true,
            detector: DetectorModel::perfect(),
            color_camera: Some(unregistered_color_camera()),
            ..SeqOptions::default()
        };
        let (motion, _) =
            motion_poses(&model, &MotionSource::parse("walk").unwrap(), &opts).unwrap();
        write_sequence(
            &model,
            &motion,
            &out,
            &Calibration::default(),
            &opts,
            &no_progress,
        )
        .unwrap();
        let seq = Sequence::open(&out).unwrap();
        let color = seq.color_calibration().expect("its own colour calibration");
        assert_eq!(
            (color.intrinsics.width, color.intrinsics.height),
            (1280, 720)
        );
        assert_eq!(
            image::image_dimensions(seq.color_path(0).unwrap()).unwrap(),
            (1280, 720)
        );
        let map = seq.color_to_depth();
        assert!(!map.is_registered());
        let ratio = ColorToDepth::Scaled {
            sx: 0.5,
            sy: 480.0 / 720.0,
        };
        let k = seq.calibration().intrinsics;
        let (mut mapped, mut scaled) = (Vec::new(), Vec::new());
        for i in 0..seq.len() {
            let f = seq.frame(i).unwrap();
            let truth = f.ground_truth.unwrap();
            let person = &f.detections.unwrap().people[0];
            // BODY_25 elbows, wrists, knees, ankles against the same joints of the truth.
            for (b25, gt) in [
                (3, "r_elbow"),
                (4, "r_wrist"),
                (6, "l_elbow"),
                (7, "l_wrist"),
                (10, "r_knee"),
                (11, "r_ankle"),
                (13, "l_knee"),
                (14, "l_ankle"),
            ] {
                let kp = person.keypoints[b25];
                let gi = avatar::body::pose::EVAL_JOINTS
                    .iter()
                    .position(|n| *n == gt)
                    .unwrap();
                let Some(p) = truth[gi] else { continue };
                let want = k.project(&p).unwrap();
                let uv = [Some(nalgebra::Point2::new(kp.x_px, kp.y_px))];
                mapped.push((map.map_joints(&uv, &f.depth)[0].unwrap() - want).norm());
                scaled.push((ratio.map_joints(&uv, &f.depth)[0].unwrap() - want).norm());
            }
        }
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        println!(
            "mapped {:.2} px, scaled {:.2} px over {}",
            mean(&mapped),
            mean(&scaled),
            mapped.len()
        );
        // Measured: 0.09 px through both calibrations (a joint's depth read off the surface in
        // front of it), 13.4 px by the size ratio.
        assert!(mean(&mapped) < 1.5, "mapped {:.2} px", mean(&mapped));
        assert!(mean(&scaled) > 4.0, "scaled {:.2} px", mean(&scaled));
    }

    /// A furnished room: the table, chair and shelf stand in the depth image beside the
    /// person, nearer than the wall behind them, and nowhere else changes.
    #[test]
    fn a_furnished_room_puts_its_furniture_beside_the_person() {
        use avatar::synth::detector::DetectorModel;
        let dir = tempfile::tempdir().unwrap();
        let model = avatar::models::by_name("M1").unwrap();
        let film = |furnished: bool, name: &str| {
            let opts = SeqOptions {
                frames: Some(1),
                clean: true,
                detector: DetectorModel::perfect(),
                furnished,
                ..SeqOptions::default()
            };
            let (motion, _) =
                motion_poses(&model, &MotionSource::parse("walk").unwrap(), &opts).unwrap();
            let out = dir.path().join(name);
            write_sequence(
                &model,
                &motion,
                &out,
                &Calibration::default(),
                &opts,
                &no_progress,
            )
            .unwrap();
            io::depth::read(&out.join("depth/000000.png"), 1.0).unwrap()
        };
        let (bare, furnished) = (film(false, "bare"), film(true, "furnished"));
        let (mut nearer, mut farther) = (0usize, 0usize);
        for (a, b) in bare.mm.iter().zip(&furnished.mm) {
            if *b > 0.0 && (*a == 0.0 || *b < *a - 100.0) {
                nearer += 1;
            } else if *a > 0.0 && *b > *a + 100.0 {
                farther += 1;
            }
        }
        let share = nearer as f64 / bare.mm.len() as f64;
        println!("furniture covers {:.1}% of the image", 100.0 * share);
        // Measured: 14.6% of the image; nothing lies farther than in the bare room.
        assert!(
            share > 0.05,
            "furniture covers {:.1}% of the image",
            100.0 * share
        );
        assert_eq!(farther, 0);
    }
}
