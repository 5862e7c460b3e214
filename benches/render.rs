//! Renders per second of the CPU batch renderer (`docs/render.md`): a ~1.2k- and a ~16k-triangle
//! built-in body, 64x64 zoomed and 160x120 full-image tiles, batches of 64 poses (DQS skinning
//! fused with rasterization), on all cores and on one.
//!
//! `cargo bench --bench render` (or `-- --seconds 3` for steadier figures).

mod common;

use avatar::body::Model;
use avatar::body::builtin::{BodyField, Preset, Style};
use avatar::body::human::Pose;
use avatar::body::pose::ANGLE_LIMITS;
use avatar::geom::camera::Calibration;
use avatar::models::{BuildBody, BuildOptions};
use avatar::render::{BatchRenderer, DepthTile, View, Viewport};
use nalgebra::{UnitQuaternion, Vector3};
use std::time::{Duration, Instant};

const BATCH: usize = 64;

/// Seeded poses facing the camera at 2.5 m, angles within a third of their ranges.
fn poses(n: usize) -> Vec<Pose> {
    let mut next = common::uniform();
    (0..n)
        .map(|_| {
            let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), (next() - 0.5) * 1.2);
            let mut p = Pose::rest(Vector3::new(0.0, 0.0, 2500.0), q);
            for (a, &(lo, hi)) in p.angles.iter_mut().zip(&ANGLE_LIMITS) {
                *a = ((lo + (hi - lo) * next()) / 3.0).clamp(lo, hi);
            }
            p
        })
        .collect()
}

/// A square viewport around what the body covers in the full image under `poses`, plus margin.
fn body_viewport(r: &mut BatchRenderer, poses: &[Pose], calib: &Calibration) -> Viewport {
    let view = View::full(calib).expect("default calibration");
    let mut tile = DepthTile::new();
    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
    for pose in poses {
        r.render_depth(pose, &view, &mut tile);
        for y in 0..tile.height() {
            for x in 0..tile.width() {
                if tile.at(x, y) > 0.0 {
                    lo = (lo.0.min(x as f64), lo.1.min(y as f64));
                    hi = (hi.0.max(x as f64), hi.1.max(y as f64));
                }
            }
        }
    }
    Viewport::enclosing(lo, hi, 8.0).with_aspect(64, 64)
}

/// Renders per second over at least `seconds` of batches: the mean, and the best batch (robust
/// to other load on a shared machine).
fn measure(r: &mut BatchRenderer, poses: &[Pose], view: &View, seconds: f64) -> (f64, f64) {
    let mut out = vec![0.0f32; poses.len() * view.pixels()];
    for _ in 0..2 {
        r.render_depth_batch(poses, view, &mut out);
    }
    let start = Instant::now();
    let (mut batches, mut best) = (0usize, f64::MAX);
    while start.elapsed() < Duration::from_secs_f64(seconds) {
        let t = Instant::now();
        r.render_depth_batch(poses, view, &mut out);
        best = best.min(t.elapsed().as_secs_f64());
        batches += 1;
    }
    std::hint::black_box(&out);
    let n = poses.len() as f64;
    (batches as f64 * n / start.elapsed().as_secs_f64(), n / best)
}

/// The 1-minute load average (Linux), to tell a busy machine's figures apart.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn main() {
    let seconds = common::flag("--seconds")
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(1.0);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let t = Instant::now();
    let small = BodyField::new(&Preset::M1.shape(), Style::Smooth)
        .and_then(|f| {
            f.build(&BuildOptions {
                // From the default 8 mm grid the decimator stalls near 2.4k triangles.
                grid_mm: 12.0,
                triangles: Some(1200),
            })
        })
        .expect("small M1");
    let large = avatar::models::by_name("M1").expect("M1");
    eprintln!("bodies built in {:.1} s", t.elapsed().as_secs_f64());
    let calib = Calibration::default();
    let poses = poses(BATCH);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    println!(
        "nproc {cores}, rayon threads {}, batch {BATCH} poses, DQS, {seconds} s a row, load {}",
        rayon::current_num_threads(),
        load_average()
    );
    println!(
        "| body | triangles | tile | faces | renders/s all cores: mean, best batch | one core: mean, best batch | µs/render one core, best |"
    );
    println!("| --- | ---: | --- | --- | ---: | ---: | ---: |");
    let models: [(&str, &Model); 2] = [("M1 small", &small), ("M1", &large)];
    for (name, model) in models {
        let mut r = BatchRenderer::new(model).expect("a rigged body");
        let vp = body_viewport(&mut r, &poses, &calib);
        let views = [
            ("64x64 zoomed", View::zoomed(&calib, vp, 64, 64)),
            (
                "160x120 full",
                View::zoomed(&calib, Viewport::full(&calib.intrinsics), 160, 120),
            ),
        ];
        for (tile, view) in views {
            let view = view.expect("a valid view");
            for cull in [false, true] {
                let view = view.with_backface_culling(cull);
                let all = measure(&mut r, &poses, &view, seconds);
                let single = one.install(|| measure(&mut r, &poses, &view, seconds));
                println!(
                    "| {name} | {} | {tile} | {} | {:.0}, {:.0} | {:.0}, {:.0} | {:.0} |",
                    model.mesh.triangle_count(),
                    if cull { "front" } else { "both" },
                    all.0,
                    all.1,
                    single.0,
                    single.1,
                    1e6 / single.1
                );
            }
        }
    }
    println!("load at the end {}", load_average());
}
