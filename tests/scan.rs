//! `avatar scan`, step by step on small synthetic inputs (a sphere and a box on a floor), and end
//! to end on a synthetic person.

mod common;

use avatar::geom::SensorNoise;
use avatar::geom::{Calibration, Intrinsics};
use avatar::io::depth::DepthFrame;
use avatar::mesh::Mesh;
use avatar::mesh::closest::TriangleIndex;
use avatar::mesh::distance::{sample_surface, summary};
use avatar::render::{DepthTile, View, render_depth};
use avatar::scan::{self, fuse, segment, surface, tsdf::Tsdf};
use avatar::synth::scene::CameraPlacement;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::SeedableRng;

/// The shared test icosphere as a mesh (mm, f32).
fn icosphere(centre: Point3<f32>, r: f32, levels: u32) -> Mesh {
    let c = centre.coords.cast::<f64>();
    let (ps, triangles) = common::shapes::icosphere(levels, c, r as f64);
    Mesh {
        positions: ps.iter().map(|p| Point3::from(p.cast::<f32>())).collect(),
        triangles,
        ..Mesh::default()
    }
}

fn append(a: &mut Mesh, b: &Mesh) {
    let base = a.positions.len() as u32;
    a.positions.extend(&b.positions);
    a.triangles
        .extend(b.triangles.iter().map(|t| t.map(|i| i + base)));
}

/// A box (400 x 500 x 300 mm) on the floor, turned 30 degrees so each face shows in two views,
/// with a sphere (r 180) on it, off-centre so that turning matters.
fn object() -> Mesh {
    let mut m = Mesh::cuboid(
        Point3::new(0.0, 250.0, 0.0),
        Vector3::new(400.0, 500.0, 300.0),
    );
    let r = box_turn();
    for p in &mut m.positions {
        *p = r * *p;
    }
    append(&mut m, &icosphere(Point3::new(60.0, 650.0, 20.0), 180.0, 4));
    m
}

fn box_turn() -> Rotation3<f32> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), 30f32.to_radians())
}

fn object_distance(p: &Point3<f32>) -> f32 {
    let local = box_turn().inverse() * p;
    let q = (local - Point3::new(0.0, 250.0, 0.0)).abs() - Vector3::new(200.0, 250.0, 150.0);
    let b = q.sup(&Vector3::zeros()).norm() + q.x.max(q.y).max(q.z).min(0.0);
    let s = (p - Point3::new(60.0, 650.0, 20.0)).norm() - 180.0;
    b.min(s)
}

/// Depth of the object turned by `turn_deg` on a floor with a wall, seen from `camera`.
fn view_depth(camera: &CameraPlacement, turn_deg: f32, calib: &Calibration) -> DepthFrame {
    view_depth_at(camera, turn_deg, Vector3::zeros(), calib)
}

/// Depth of the object turned by `turn_deg` and then moved by `step` (world, mm).
fn view_depth_at(
    camera: &CameraPlacement,
    turn_deg: f32,
    step: Vector3<f32>,
    calib: &Calibration,
) -> DepthFrame {
    let mut scene = Mesh::default();
    let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), turn_deg.to_radians());
    let mut obj = object();
    for p in &mut obj.positions {
        *p = rot * *p + step;
    }
    append(&mut scene, &obj);
    // Floor and back wall, as two big quads each split into a grid.
    let mut room = Mesh::default();
    for (o, u, v) in [
        (
            Point3::new(-3000.0, 0.0, -1500.0),
            Vector3::new(6000.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 4500.0),
        ),
        (
            Point3::new(-3000.0, 0.0, -1500.0),
            Vector3::new(6000.0, 0.0, 0.0),
            Vector3::new(0.0, 3000.0, 0.0),
        ),
    ] {
        let base = room.positions.len() as u32;
        let n = 12;
        for j in 0..=n {
            for i in 0..=n {
                room.positions
                    .push(o + u * (i as f32 / n as f32) + v * (j as f32 / n as f32));
            }
        }
        for j in 0..n {
            for i in 0..n {
                let a = base + j * (n + 1) + i;
                room.triangles
                    .extend([[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]);
            }
        }
    }
    append(&mut scene, &room);
    let cw = camera.camera_from_world().to_homogeneous();
    for p in &mut scene.positions {
        *p = cw.transform_point(p);
    }
    let mut tile = DepthTile::new();
    render_depth(
        &scene.positions,
        &scene.triangles,
        &View::full(calib).unwrap(),
        &mut tile,
    );
    tile.to_frame()
}

/// Mean and 95th percentile of the scanned surface's distance to the true object, taken back
/// into the object's world frame (turn axis at the origin) through view 0's camera.
fn distance_to_object(mesh: &Mesh, report: &scan::ScanReport) -> (f32, f32) {
    let a2c = nalgebra::Matrix4::from_row_slice(&report.avatar_to_view0_camera);
    let w_from_c = camera().camera_from_world().inverse().to_homogeneous();
    let mut d: Vec<f32> = mesh
        .positions
        .iter()
        .map(|p| object_distance(&(w_from_c * a2c).transform_point(p)).abs())
        .collect();
    d.sort_by(|a, b| a.total_cmp(b));
    let mean = d.iter().sum::<f32>() / d.len() as f32;
    (mean, d[d.len() * 95 / 100])
}

fn camera() -> CameraPlacement {
    CameraPlacement::aimed(1100.0, 1800.0, 450.0)
}

#[test]
fn fusing_noisy_frames_averages_the_noise_away_and_flags_motion() {
    let calib = Calibration::default();
    let clean = view_depth(&camera(), 0.0, &calib);
    let noise = SensorNoise {
        edge_dropout: 0.0,
        ..SensorNoise::default()
    };
    let frames: Vec<DepthFrame> = (0..20)
        .map(|i| {
            let mut d = clean.clone();
            noise.apply(
                &mut d,
                &calib.intrinsics,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64(i),
            );
            d
        })
        .collect();
    let fused = fuse::fuse_frames(&frames).unwrap();
    // The object, 1.6-2.1 m away: one frame has sigma ~4-6 mm there; twenty average to ~1.1-1.4
    // mm (a mean absolute error of ~0.9-1.1 mm).
    let errs: Vec<f32> = clean
        .mm
        .iter()
        .zip(&fused.depth.mm)
        .filter(|(c, f)| **c > 0.0 && **c < 2100.0 && **f > 0.0)
        .map(|(c, f)| (c - f).abs())
        .collect();
    let mean = errs.iter().sum::<f32>() / errs.len() as f32;
    assert!(
        errs.len() > 20_000 && mean < 1.3,
        "mean fused error {mean} mm over {}",
        errs.len()
    );
    assert!(fuse::fuse_frames(&[]).is_err());
    let small = DepthFrame::zeros(10, 10);
    let e = fuse::fuse_frames(&[clean.clone(), small])
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 1 is 10x10"), "{e}");
}

#[test]
fn floor_and_subject_are_found() {
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let depth = view_depth(&camera(), 0.0, &calib);
    let pts: Vec<Point3<f32>> = (0..depth.mm.len())
        .filter(|&i| depth.mm[i] > 0.0)
        .map(|i| k.backproject((i % 640) as f32, (i / 640) as f32, depth.mm[i]))
        .collect();
    let floor = segment::fit_floor(&pts).unwrap();
    // The true floor in the camera frame: world y = 0.
    let cw = camera().camera_from_world().to_homogeneous();
    let true_up = cw.transform_vector(&Vector3::y());
    assert!(
        floor.normal.angle(&true_up).to_degrees() < 0.5,
        "{}",
        floor.normal
    );
    let origin_cam = cw.transform_point(&Point3::origin());
    assert!(floor.signed_distance(&origin_cam).abs() < 3.0);
    let mask = segment::segment_subject(&depth, &k, &floor).unwrap();
    let w_from_c = cw.try_inverse().unwrap();
    let (mut tp, mut fp, mut fneg) = (0, 0, 0);
    for (i, (&masked, &z)) in mask.iter().zip(&depth.mm).enumerate() {
        if z <= 0.0 {
            continue;
        }
        let p = w_from_c.transform_point(&k.backproject((i % 640) as f32, (i / 640) as f32, z));
        let on_object = object_distance(&p).abs() < 5.0 && p.y > 16.0;
        match (masked, on_object) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fneg += 1,
            _ => {}
        }
    }
    assert!(fp * 100 < tp && fneg * 50 < tp, "tp {tp} fp {fp} fn {fneg}");
}

#[test]
fn tsdf_raycast_reproduces_the_integrated_depth() {
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let depth = view_depth(&camera(), 0.0, &calib);
    let cw = camera().camera_from_world().to_homogeneous();
    let mut vol = Tsdf::new(
        Point3::new(-400.0, -20.0, -400.0),
        Point3::new(400.0, 900.0, 400.0),
        5.0,
        20.0,
    );
    vol.integrate(&depth, &depth, &k, &cw);
    let map = vol.raycast(&k, &cw, 1);
    let (mut n, mut sum) = (0, 0.0f32);
    let mut errs = Vec::new();
    for (i, c) in map.cells.iter().enumerate() {
        let Some((p, _)) = c else { continue };
        let z = cw.transform_point(p).z;
        let d = depth.mm[i];
        if d > 0.0
            && object_distance(&cw.try_inverse().unwrap().transform_point(&k.backproject(
                (i % 640) as f32,
                (i / 640) as f32,
                d,
            )))
            .abs()
                < 2.0
        {
            let e = (z - d).abs();
            errs.push(e);
            sum += e;
            n += 1;
        }
    }
    assert!(n > 10_000, "{n} object pixels raycast");
    assert!(sum / (n as f32) < 0.5, "mean {} mm", sum / n as f32);
    errs.sort_by(|a, b| a.total_cmp(b));
    let p99 = errs[errs.len() * 99 / 100];
    assert!(
        p99 < 3.0,
        "99th percentile {p99} mm (grazing silhouette pixels are the rest)"
    );
}

/// Registration casts rays lazily, only where its points land: each cell must be what the full
/// raycast gives, from any pose, and the volume handed over whole must close the same surface
/// as one lent.
#[test]
fn lazy_raycast_and_owned_extraction_match_the_plain_ones() {
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let cw = camera().camera_from_world().to_homogeneous();
    let mut vol = Tsdf::new(
        Point3::new(-400.0, -20.0, -400.0),
        Point3::new(400.0, 900.0, 400.0),
        5.0,
        20.0,
    );
    for turn in [0.0f32, 90.0] {
        let depth = view_depth(&camera(), turn, &calib);
        let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), turn.to_radians());
        vol.integrate(&depth, &depth, &k, &(cw * rot.to_homogeneous()));
    }
    let bits = |c: &Option<(Point3<f32>, Vector3<f32>)>| {
        c.map(|(p, n)| (p.coords.map(f32::to_bits), n.map(f32::to_bits)))
    };
    for (turn, step) in [(0.0f32, 2), (35.0, 2), (90.0, 1), (200.0, 3)] {
        let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), turn.to_radians());
        let pose = cw * rot.to_homogeneous();
        let full = vol.raycast(&k, &pose, step);
        let lazy = vol.raycast_lazy(&k, &pose, step);
        assert_eq!(
            (lazy.width(), lazy.height(), lazy.step()),
            (full.width, full.height, full.step)
        );
        let hits = full.cells.iter().filter(|c| c.is_some()).count();
        assert!(hits > 1000, "{hits} hits at {turn} degrees");
        // Asked out of order, some twice.
        for i in (0..full.cells.len()).rev().chain(0..100) {
            assert_eq!(
                bits(&lazy.cell(i)),
                bits(&full.cells[i]),
                "cell {i} at {turn}"
            );
        }
    }
    let opts = surface::SurfaceOptions::default();
    let lent = surface::extract_surface(&vol, 0.0, &opts);
    let owned = surface::extract_surface_from(vol.clone(), 0.0, &opts);
    assert!(lent.triangle_count() > 10_000);
    assert_eq!(lent.triangles, owned.triangles);
    assert_eq!(lent.positions, owned.positions);
}

fn write_scan(dir: &std::path::Path, noisy: bool, frames: usize) {
    let calib = Calibration::default();
    let mut w = avatar::io::sequence::ScanWriter::create(dir, &calib).unwrap();
    for view in 0..4 {
        let clean = view_depth(&camera(), 90.0 * view as f32, &calib);
        for f in 0..frames {
            let mut d = clean.clone();
            if noisy {
                SensorNoise::default().apply(
                    &mut d,
                    &calib.intrinsics,
                    &mut rand_chacha::ChaCha8Rng::seed_from_u64((view * 100 + f) as u64),
                );
            }
            w.write_frame(
                view,
                f,
                Some(&image::RgbImage::from_pixel(
                    640,
                    480,
                    image::Rgb([200, 100, 50]),
                )),
                &d,
            )
            .unwrap();
        }
    }
    w.finish(None, None).unwrap();
}

#[test]
fn four_views_of_a_box_and_sphere_register_and_close_into_one_surface() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("scan");
    write_scan(&scan_dir, true, 8);
    let folder = avatar::io::sequence::ScanFolder::open(&scan_dir).unwrap();
    let (mesh, report) =
        scan::reconstruct(&folder, &scan::ScanOptions::default(), &|_| {}).unwrap();
    for (v, want) in report.views.iter().zip([0.0, 90.0, 180.0, 270.0]) {
        assert!(v.fused, "view {} not fused: {v:?}", v.view);
        assert!(
            (v.turn_deg - want).abs() < 0.5,
            "view {} turn {} deg",
            v.view,
            v.turn_deg
        );
    }
    assert!(
        mesh.topology().is_watertight_manifold(),
        "{:?}",
        mesh.topology()
    );
    let (mean, p95) = distance_to_object(&mesh, &report);
    // Noise is ~1 mm after fusion; the box's sharp edges round off by a voxel or two.
    assert!(
        mean < 3.0 && p95 < 7.0,
        "distance to the true object: mean {mean:.2} mm, p95 {p95:.2} mm"
    );
}

/// Writes a noisy 4-view scan of the object standing as `stances` say (turn degrees, world x
/// and z step mm); a view whose stance is `None` shows the empty room.
fn write_stances(dir: &std::path::Path, stances: &[Option<(f32, f32, f32)>]) {
    let calib = Calibration::default();
    let mut w = avatar::io::sequence::ScanWriter::create(dir, &calib).unwrap();
    for (view, stance) in stances.iter().enumerate() {
        let clean = match stance {
            Some((turn, x, z)) => {
                view_depth_at(&camera(), *turn, Vector3::new(*x, 0.0, *z), &calib)
            }
            // The object far off to the side, out of the image.
            None => view_depth_at(&camera(), 0.0, Vector3::new(6000.0, 0.0, 0.0), &calib),
        };
        for f in 0..6 {
            let mut d = clean.clone();
            SensorNoise::default().apply(
                &mut d,
                &calib.intrinsics,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64((view * 100 + f) as u64),
            );
            w.write_frame(view, f, None, &d).unwrap();
        }
    }
    w.finish(None, None).unwrap();
}

/// A subject that turns 80, 105 and 95 degrees instead of 90 and steps up to 20 cm off the
/// spot: every view found and fused (before, such a view was left out: a first guess from the
/// nominal turn is outside ICP's reach), the turns to half a degree, the surface on the object.
/// (A box turned by 115 degrees shows its neighbour view hardly a face in common, and looks
/// alike turned back by 65: the people of `synth scan` cover the wider turns.)
#[test]
fn turns_off_the_mark_and_steps_register() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("scan");
    let stances = [
        (0.0, 0.0, 0.0),
        (80.0, 200.0, -40.0),
        (185.0, -120.0, 110.0),
        (280.0, 60.0, -150.0),
    ];
    write_stances(&scan_dir, &stances.map(Some));
    let folder = avatar::io::sequence::ScanFolder::open(&scan_dir).unwrap();
    let (mesh, report) =
        scan::reconstruct(&folder, &scan::ScanOptions::default(), &|_| {}).unwrap();
    for (v, want) in report.views.iter().zip(stances) {
        assert!(v.fused, "view {} not fused: {v:?}", v.view);
        assert!(
            (v.turn_deg - want.0).abs() < 0.5,
            "view {} turn {} deg, true {}",
            v.view,
            v.turn_deg,
            want.0
        );
    }
    let (mean, p95) = distance_to_object(&mesh, &report);
    // Measured 2.09 / 7.76 mm; 2.00 / 6.21 standing still at quarter turns (the steps take the
    // box farther from the camera and to the image's sides, where the sensor is noisier).
    assert!(
        mean < 3.0 && p95 < 9.0,
        "distance to the true object: mean {mean:.2} mm, p95 {p95:.2} mm"
    );
    assert!(
        report.pairs.iter().all(|p| !p.dropped),
        "{:?}",
        report.pairs
    );
}

/// A view where the subject is not in the image fails the scan, naming the view; with
/// `allow_missing_views` the others close the surface and a warning says which view is missing.
#[test]
fn a_view_that_does_not_register_fails_the_scan_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("scan");
    write_stances(
        &scan_dir,
        &[
            Some((0.0, 0.0, 0.0)),
            Some((90.0, 0.0, 0.0)),
            None,
            Some((270.0, 0.0, 0.0)),
        ],
    );
    let folder = avatar::io::sequence::ScanFolder::open(&scan_dir).unwrap();
    let e = scan::reconstruct(&folder, &scan::ScanOptions::default(), &|_| {}).unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("view2") && e.contains("--allow-missing-views"),
        "{e}"
    );
    let options = scan::ScanOptions {
        allow_missing_views: true,
        ..Default::default()
    };
    let (mesh, report) = scan::reconstruct(&folder, &options, &|_| {}).unwrap();
    assert!(!report.views[2].fused && report.views.iter().filter(|v| v.fused).count() == 3);
    assert!(
        report.warnings.iter().any(|w| w.contains("view2")),
        "{:?}",
        report.warnings
    );
    assert!(mesh.topology().is_watertight_manifold());
}

#[test]
fn one_view_still_gives_a_closed_surface() {
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let depth = view_depth(&camera(), 0.0, &calib);
    let cw = camera().camera_from_world().to_homogeneous();
    let mut vol = Tsdf::new(
        Point3::new(-400.0, -20.0, -400.0),
        Point3::new(400.0, 900.0, 400.0),
        5.0,
        20.0,
    );
    let pts: Vec<Point3<f32>> = (0..depth.mm.len())
        .filter(|&i| depth.mm[i] > 0.0)
        .map(|i| k.backproject((i % 640) as f32, (i / 640) as f32, depth.mm[i]))
        .collect();
    let floor = segment::fit_floor(&pts).unwrap();
    let mask = segment::segment_subject(&depth, &k, &floor).unwrap();
    let mut subject = depth.clone();
    for (v, m) in subject.mm.iter_mut().zip(&mask) {
        if !m {
            *v = 0.0;
        }
    }
    vol.integrate(&subject, &depth, &k, &cw);
    let mesh = surface::extract_surface(&vol, 0.0, &surface::SurfaceOptions::default());
    assert!(
        mesh.topology().is_watertight_manifold(),
        "{:?}",
        mesh.topology()
    );
    // Where the camera saw the object, the surface lies on it.
    let seen: Vec<f32> = mesh
        .positions
        .iter()
        .filter(|p| {
            let c = cw.transform_point(p);
            k.project(&c).is_some_and(|px| {
                let d = subject.at(px.x.round() as u32, px.y.round() as u32);
                d > 0.0 && (d - c.z).abs() < 5.0
            })
        })
        .map(|p| object_distance(p).abs())
        .collect();
    let mean = seen.iter().sum::<f32>() / seen.len().max(1) as f32;
    assert!(
        seen.len() > 5000 && mean < 1.0,
        "seen surface: {} vertices, mean {mean:.2} mm",
        seen.len()
    );
}

#[test]
fn bad_scans_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    // An empty room: no subject.
    let calib = Calibration::default();
    let mut w =
        avatar::io::sequence::ScanWriter::create(&dir.path().join("empty"), &calib).unwrap();
    let k: Intrinsics = calib.intrinsics;
    let mut floor_only = DepthFrame::zeros(640, 480);
    let cw = camera().camera_from_world().to_homogeneous();
    let wc = cw.try_inverse().unwrap();
    for v in 0..480u32 {
        for u in 0..640u32 {
            // Ray-floor intersection.
            let ray = wc.transform_vector(&k.backproject(u as f32, v as f32, 1.0).coords);
            let eye = wc.transform_point(&Point3::origin());
            if ray.y < -1e-3 {
                let t = -eye.y / ray.y;
                let z = cw.transform_point(&(eye + ray * t)).z;
                if z < 6000.0 {
                    floor_only.mm[(v * 640 + u) as usize] = z;
                }
            }
        }
    }
    for view in 0..4 {
        w.write_frame(view, 0, None, &floor_only).unwrap();
    }
    w.finish(None, None).unwrap();
    let folder = avatar::io::sequence::ScanFolder::open(&dir.path().join("empty")).unwrap();
    let e = scan::reconstruct(&folder, &scan::ScanOptions::default(), &|_| {}).unwrap_err();
    assert!(format!("{e:#}").contains("no subject"), "{e:#}");
}

/// `avatar synth scan` then `avatar scan`, through the binary: a watertight surface within the
/// issue's accuracy bounds, turns within half a degree.
#[test]
fn scan_runs_end_to_end_on_a_synthetic_person() {
    let (mean, p95, _) = scan_synthetic_f1(&[]);
    // Four frames a view is noisier than the benchmark's thirty: the bounds still hold.
    assert!(
        mean < 2.5 && p95 < 9.0,
        "Chamfer mean {mean:.2} mm, p95 {p95:.2} mm"
    );
}

/// A person who turns 90 degrees give or take 10 (one sigma) and steps 6 cm off the spot
/// (one sigma per axis) between views, as people do: every view registered, the turns within
/// half a degree of the true ones, the surface within the still scan's bounds (before, the
/// views after the first were left out and the surface was closed from one view).
#[test]
fn a_person_who_turns_off_the_mark_and_steps_is_scanned() {
    for seed in ["1", "2"] {
        let (mean, p95, _) =
            scan_synthetic_f1(&["--turn-error", "10", "--step", "60", "--seed", seed]);
        println!("seed {seed}: Chamfer mean {mean:.2} mm, p95 {p95:.2} mm");
        assert!(
            mean < 2.5 && p95 < 9.0,
            "seed {seed}: Chamfer mean {mean:.2} mm, p95 {p95:.2} mm"
        );
    }
}

/// A person who turns 60 degrees each time (or 120) and steps up to 27 cm aside, seen through
/// 4 frames a view: every view registers to within 1.5 degrees. Four turns of 60 end half a
/// turn from the first view; the loop edge back to it was searched at 90 +- 45 degrees, came
/// out wrong, and outvoted a right neighbour's (views 2 and 3 were put at 300 and 0 degrees).
#[test]
fn a_person_turning_60_or_120_degrees_and_stepping_is_registered() {
    for turn in ["60", "120"] {
        let (mean, _, _) =
            scan_synthetic_f1_with(&["--turn", turn, "--step", "100", "--seed", "4"], &[], 1.5);
        println!("turns of {turn} degrees: Chamfer mean {mean:.2} mm");
    }
}

/// A person whose shoulders and elbows drift by up to 10 degrees between views (a T-pose is
/// not held identically four times): with each view's arms posed against the views before it
/// (`--pose-arms`), the surface is well within the rigid fusion's error, whose arms lie doubled
/// and carved.
#[test]
fn arms_that_drift_between_views_are_posed_not_doubled() {
    // Drifted arms still pull the trunk's fit a little (measured: view 2 turned 0.94 degrees too
    // far), hence the wider turn tolerance.
    let drift = ["--arm-drift", "10", "--seed", "3"];
    let (posed, posed_p95, _) = scan_synthetic_f1_with(&drift, &["--pose-arms"], 2.5);
    let (rigid, rigid_p95, _) = scan_synthetic_f1_with(&drift, &[], 2.5);
    println!(
        "arm drift: posed {posed:.2} / {posed_p95:.2} mm, rigid {rigid:.2} / {rigid_p95:.2} mm"
    );
    assert!(
        posed < 0.7 * rigid && posed < 2.5,
        "posed {posed:.2} mm, rigid {rigid:.2} mm"
    );
}

/// The same frames give the same surface byte for byte on one thread or several: the arm
/// search's 0.5-degree grid turns on differences as small as a sum's rounding, and sums split
/// where the thread scheduling fell moved one M2 scan from 1.37 to 1.51 mm under load.
#[test]
fn a_scan_is_the_same_on_any_number_of_threads() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("m2");
    let frames = frames.to_str().unwrap();
    common::ok(&[
        "synth",
        "scan",
        "--person",
        "M2",
        "--frames",
        "10",
        "--seed",
        "2",
        "--arm-drift",
        "10",
        "-o",
        frames,
    ]);
    let scan = |threads: usize| -> Vec<u8> {
        let out = dir.path().join(format!("t{threads}.ply"));
        let out_arg = out.to_str().unwrap();
        common::ok_on_threads(
            Some(threads),
            &["scan", frames, "-o", out_arg, "--pose-arms"],
        );
        std::fs::read(out).unwrap()
    };
    let one = scan(1);
    assert!(
        one == scan(3),
        "one thread and three wrote different surfaces"
    );
}

/// A table, a chair and a shelf beside the person, at the person's depth: the scan keeps the
/// person alone (before, the furniture was fused in: 4 million vertices, the last view lost).
#[test]
fn a_furnished_room_is_left_out_of_the_scan() {
    let (mean, p95, _) = scan_synthetic_f1(&["--furnished"]);
    println!("furnished: Chamfer mean {mean:.2} mm, p95 {p95:.2} mm");
    // Measured 1.11 mm mean, 2.84 p95 (F2 at 10 frames a view: 1.38, against 1.05 bare).
    assert!(
        mean < 3.0 && p95 < 10.0,
        "Chamfer mean {mean:.2} mm, p95 {p95:.2} mm"
    );
}

/// Colour through its own camera (an unregistered sensor: another lens, 30 mm aside) lands on
/// the surface where it belongs: each vertex's colour is that of the true surface there, as
/// closely as through a registered sensor.
#[test]
fn an_unregistered_colour_camera_colours_the_surface_where_it_belongs() {
    let (_, _, registered) = scan_synthetic_f1(&[]);
    let (mean, _, unregistered) = scan_synthetic_f1(&["--unregistered"]);
    println!(
        "colour error: registered {registered:.4}, unregistered {unregistered:.4} (0..1 per channel)"
    );
    assert!(mean < 3.0, "Chamfer mean {mean:.2} mm");
    assert!(
        unregistered < 1.25 * registered + 0.01,
        "colour error {unregistered:.4} through its own camera against {registered:.4}"
    );
}

/// `synth scan` of F1 (4 frames a view, `extra` flags), `scan`, and the Chamfer distance's mean
/// and p95 against the true surface, and the mean colour error (0..1 per channel, against the
/// nearest true vertex); asserts the views registered and the surface is closed.
fn scan_synthetic_f1(extra: &[&str]) -> (f32, f32, f32) {
    scan_synthetic_f1_with(extra, &[], 0.5)
}

/// `scan_synthetic_f1`, with `scan_flags` given to `avatar scan` and the turns checked to
/// `turn_tolerance_deg`.
fn scan_synthetic_f1_with(
    extra: &[&str],
    scan_flags: &[&str],
    turn_tolerance_deg: f64,
) -> (f32, f32, f32) {
    let dir = tempfile::tempdir().unwrap();
    let (scan_dir, out) = (dir.path().join("f1"), dir.path().join("f1.ply"));
    let bin = env!("CARGO_BIN_EXE_avatar");
    let run = |args: &[&str]| {
        let o = std::process::Command::new(bin).args(args).output().unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    run(&[
        "synth",
        "scan",
        "--person",
        "F1",
        "--frames",
        "4",
        "-o",
        scan_dir.to_str().unwrap(),
    ]
    .iter()
    .chain(extra)
    .copied()
    .collect::<Vec<_>>());
    let said = run(&[
        "scan",
        scan_dir.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]
    .iter()
    .chain(scan_flags)
    .copied()
    .collect::<Vec<_>>());
    assert!(
        said.contains("watertight") && !said.contains("NOT"),
        "{said}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("f1.scan.json")).unwrap())
            .unwrap();
    // The true turns, as synth scan wrote them.
    let truth = std::fs::read_to_string(scan_dir.join("groundTruthViews.csv")).unwrap();
    let true_turns: Vec<f64> = truth
        .lines()
        .skip(1)
        .map(|l| l.split(';').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(true_turns.len(), 4);
    for (v, want) in json["views"].as_array().unwrap().iter().zip(true_turns) {
        let turn = v["turn_deg"].as_f64().unwrap();
        assert!(
            ((turn - want + 180.0).rem_euclid(360.0) - 180.0).abs() < turn_tolerance_deg,
            "turn {turn} vs {want}"
        );
    }
    let m: Vec<f32> = json["avatar_to_view0_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let a2c = nalgebra::Matrix4::from_row_slice(&m);
    let mut ours = avatar::io::ply::read(&out).unwrap();
    assert!(ours.topology().is_watertight_manifold());
    assert!(ours.colors.is_some());
    for p in &mut ours.positions {
        *p = a2c.transform_point(p);
    }
    let gt = avatar::io::ply::read(&scan_dir.join("groundTruth.ply")).unwrap();
    let mut d = TriangleIndex::of_mesh(&gt).distances(&sample_surface(&ours, 4.0));
    d.extend(TriangleIndex::of_mesh(&ours).distances(&sample_surface(&gt, 4.0)));
    let (mean, p95) = summary(d);
    (mean, p95, colour_error(&ours, &gt))
}

/// Mean absolute colour difference between each vertex of `ours` and the nearest vertex of
/// `truth` (a 30 mm grid over the truth's vertices).
fn colour_error(ours: &avatar::mesh::Mesh, truth: &avatar::mesh::Mesh) -> f32 {
    let (Some(oc), Some(tc)) = (&ours.colors, &truth.colors) else {
        panic!("both meshes carry colours")
    };
    let cell = |p: &nalgebra::Point3<f32>| {
        [
            (p.x / 30.0).floor() as i32,
            (p.y / 30.0).floor() as i32,
            (p.z / 30.0).floor() as i32,
        ]
    };
    let mut grid: std::collections::HashMap<[i32; 3], Vec<usize>> = Default::default();
    for (i, p) in truth.positions.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i);
    }
    let (mut sum, mut n) = (0.0f32, 0usize);
    for (p, c) in ours.positions.iter().zip(oc) {
        let k = cell(p);
        let mut best = (f32::INFINITY, 0usize);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for &i in grid
                        .get(&[k[0] + dx, k[1] + dy, k[2] + dz])
                        .into_iter()
                        .flatten()
                    {
                        let d = (truth.positions[i] - p).norm_squared();
                        if d < best.0 {
                            best = (d, i);
                        }
                    }
                }
            }
        }
        if best.0.is_finite() {
            let t = tc[best.1];
            sum += (0..3).map(|ch| (c[ch] - t[ch]).abs()).sum::<f32>() / 3.0;
            n += 1;
        }
    }
    sum / n.max(1) as f32
}

/// A subject that moves during a view is reported (the per-pixel spread gives it away).
#[test]
fn a_subject_that_moved_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let scan_dir = dir.path().join("moved");
    let calib = Calibration::default();
    let mut w = avatar::io::sequence::ScanWriter::create(&scan_dir, &calib).unwrap();
    for view in 0..4 {
        for f in 0..6 {
            // View 0 wobbles by 8 degrees between frames.
            let wobble = if view == 0 && f % 2 == 1 { 8.0 } else { 0.0 };
            let d = view_depth(&camera(), 90.0 * view as f32 + wobble, &calib);
            w.write_frame(view, f, None, &d).unwrap();
        }
    }
    w.finish(None, None).unwrap();
    let folder = avatar::io::sequence::ScanFolder::open(&scan_dir).unwrap();
    let (_, report) = scan::reconstruct(&folder, &scan::ScanOptions::default(), &|_| {}).unwrap();
    assert!(
        report.views[0].moving_fraction > 0.03,
        "{:?}",
        report.views[0]
    );
    assert!(
        report.views[1].moving_fraction < 0.01,
        "{:?}",
        report.views[1]
    );
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("view0") && w.contains("move")),
        "{:?}",
        report.warnings
    );
}

/// Measurement aid, not a check (`cargo test --release --test scan -- --ignored --nocapture
/// chamfer_of_a_scan`): the Chamfer figures of `avatar scan`'s output against the scan's
/// groundTruth.ply, the way `pipeline/bench-scan` takes them (both surfaces sampled at one
/// point per 4 mm^2, in the view-0 camera frame), and, given a second output of the same scan,
/// how far the two surfaces lie apart. Env: SCAN_DIR, SCAN_MESH (its .scan.json beside it) and
/// optionally SCAN_BASE (another output of the same scan, with its .scan.json).
#[test]
#[ignore]
fn chamfer_of_a_scan() {
    let (Ok(dir), Ok(mesh)) = (std::env::var("SCAN_DIR"), std::env::var("SCAN_MESH")) else {
        eprintln!("set SCAN_DIR and SCAN_MESH");
        return;
    };
    let in_camera = |path: &str| {
        let p = std::path::Path::new(path);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(p.with_extension("scan.json")).unwrap())
                .unwrap();
        let m: Vec<f32> = json["avatar_to_view0_camera"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let a2c = nalgebra::Matrix4::from_row_slice(&m);
        let mut mesh = avatar::io::ply::read(p).unwrap();
        for q in &mut mesh.positions {
            *q = a2c.transform_point(q);
        }
        (mesh, json)
    };
    let gt = avatar::io::ply::read(&std::path::Path::new(&dir).join("groundTruth.ply")).unwrap();
    let (ours, json) = in_camera(&mesh);
    let t = ours.topology();
    let acc = TriangleIndex::of_mesh(&gt).distances(&sample_surface(&ours, 2.0));
    let comp = TriangleIndex::of_mesh(&ours).distances(&sample_surface(&gt, 2.0));
    let (am, _) = summary(acc.clone());
    let (cm, _) = summary(comp.clone());
    let (mean, p95) = summary([acc, comp].concat());
    println!(
        "{mesh}: Chamfer mean {mean:.4} mm, p95 {p95:.4} mm (accuracy {am:.4}, completeness {cm:.4}); \
         watertight manifold {}, volume {:.0} cm^3, turns {:?}",
        t.is_watertight_manifold(),
        ours.signed_volume() / 1000.0,
        json["views"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["turn_deg"].as_f64().unwrap())
            .collect::<Vec<_>>()
    );
    if let Ok(base) = std::env::var("SCAN_BASE") {
        let (other, _) = in_camera(&base);
        let there = TriangleIndex::of_mesh(&other).distances(&sample_surface(&ours, 2.0));
        let back = TriangleIndex::of_mesh(&ours).distances(&sample_surface(&other, 2.0));
        let max = there.iter().chain(&back).cloned().fold(0.0f32, f32::max);
        let (m, p) = summary([there, back].concat());
        println!("  against {base}: mean {m:.4} mm, p95 {p:.4} mm, max {max:.3} mm");
    }
}

/// Measurement aid (`-- --ignored --nocapture stage_times`): integration, raycasting and the
/// surface fit on a volume the size of a person's, for profiling the stages apart.
#[test]
#[ignore]
fn stage_times() {
    use std::time::Instant;
    let calib = Calibration::default();
    let k = calib.intrinsics;
    let cw = camera().camera_from_world().to_homogeneous();
    let depth = view_depth(&camera(), 0.0, &calib);
    let mut vol = Tsdf::new(
        Point3::new(-1000.0, -30.0, -300.0),
        Point3::new(1000.0, 1860.0, 300.0),
        5.0,
        20.0,
    );
    let best = |f: &mut dyn FnMut()| {
        (0..3)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let integrate = best(&mut || vol.integrate(&depth, &depth, &k, &cw));
    let raycast = best(&mut || {
        std::hint::black_box(vol.raycast(&k, &cw, 2));
    });
    let surface = best(&mut || {
        std::hint::black_box(surface::extract_surface(
            &vol,
            0.0,
            &surface::SurfaceOptions::default(),
        ));
    });
    println!(
        "dims {:?}: integrate {integrate:.3} s, raycast {raycast:.3} s, surface {surface:.3} s",
        vol.dims
    );
    // With SCAN_DIR, the fusion of a real scan's view 0 too.
    if let Ok(dir) = std::env::var("SCAN_DIR") {
        let folder = avatar::io::sequence::ScanFolder::open(std::path::Path::new(&dir)).unwrap();
        let view = &folder.views[0];
        let frames: Vec<DepthFrame> = (0..view.len())
            .map(|i| {
                avatar::io::depth::read(
                    view.depth_path(i).unwrap(),
                    folder.calibration.depth_unit_mm,
                )
                .unwrap()
            })
            .collect();
        let fuse = best(&mut || {
            std::hint::black_box(fuse::fuse_frames(&frames).unwrap());
        });
        println!("fuse of {} frames: {fuse:.3} s", frames.len());
    }
}
