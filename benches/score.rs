//! Hypotheses scored per second by the tracker's CPU scorer (`CpuScorer`: linear-blend skinning,
//! the rasteriser into a zoomed tile with back faces culled, the comparison with the observed
//! tile), on one core: the inner loop that sets the tracker's speed (issue 34). The body is M1
//! decimated to 2000 triangles, the tracker's model size; the observation is the body itself
//! in a 64x64 tile (the default) and in smaller ones; the hypotheses are the pose jittered as a
//! swarm spreads it. Prints µs a hypothesis from the process's CPU time (steady on a shared machine: other
//! load slows the wall clock, not the work).
//!
//! `cargo bench --bench score` (or `-- --seconds 5` for steadier figures).

mod common;

use avatar::body::builtin::{BodyField, Preset, Style};
use avatar::body::human::Pose;
use avatar::body::pose::ANGLE_LIMITS;
use avatar::body::skinning::Blend;
use avatar::geom::camera::Calibration;
use avatar::models::{BuildBody, BuildOptions};
use avatar::render::{View, Viewport};
use avatar::track::objective::{CpuScorer, DepthScorer, DepthSums};
use avatar::track::observation::{DepthTarget, PixelBox};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use std::time::Instant;

const BATCH: usize = 64;

/// The process's user + system CPU time (s), from `/proc/self/stat` (clock ticks of 10 ms).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command's closing parenthesis: utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    f.iter().sum::<f64>() / 100.0
}

fn main() {
    let seconds = common::flag("--seconds")
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(2.0);
    let model = BodyField::new(&Preset::M1.shape(), Style::Smooth)
        .and_then(|f| {
            f.build(&BuildOptions {
                grid_mm: 12.0,
                triangles: Some(2000),
            })
        })
        .expect("M1 at 2000 triangles");
    let calib = Calibration::default();
    let facing = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI);
    let mut truth = Pose::rest(Vector3::new(0.0, 0.0, 2500.0), facing);
    truth.angles[10] += 0.4;
    truth.angles[13] += 0.4;
    let mut next = common::uniform();
    let poses: Vec<Pose> = (0..BATCH)
        .map(|_| {
            let mut p = truth;
            p.root_mm += Vector3::new(next() - 0.5, next() - 0.5, next() - 0.5) * 60.0;
            for (a, &(lo, hi)) in p.angles.iter_mut().zip(&ANGLE_LIMITS) {
                *a = (*a + 0.3 * (next() - 0.5)).clamp(lo, hi);
            }
            p
        })
        .collect();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    println!(
        "M1 decimated to {} triangles, {} vertices; batches of {BATCH}; one core; {seconds} s a row",
        model.mesh.triangle_count(),
        model.mesh.positions.len()
    );
    println!("| tile | µs a hypothesis (CPU time) | hypotheses/s |");
    println!("| --- | ---: | ---: |");
    for (w, h) in [(64u32, 64u32), (48, 48), (32, 32)] {
        // The body's box in the image, with a margin, in a tile of this size (as the tracker's
        // box B), and what a perfect sensor sees of it there.
        let mut scorer = CpuScorer::new(&model, Blend::Linear).expect("a scorer");
        let mut verts = Vec::new();
        scorer.posed_vertices(&truth, &mut verts);
        let b = PixelBox::of(
            verts
                .iter()
                .filter_map(|p| calib.intrinsics.project(p))
                .map(|q| (q.x, q.y)),
        )
        .expect("the body in view");
        let viewport = Viewport::enclosing(
            (b.min.0 as f64, b.min.1 as f64),
            (b.max.0 as f64, b.max.1 as f64),
            20.0,
        )
        .with_aspect(w, h);
        let view = View::zoomed(&calib, viewport, w, h)
            .expect("a valid view")
            .with_backface_culling(true);
        let mut observed = vec![0.0f32; view.pixels()];
        scorer
            .renderer_mut()
            .render_depth_batch(&[truth], &view, &mut observed);
        let target = DepthTarget::of_body_alone(view, observed);
        let mut sums = vec![DepthSums::default(); BATCH];
        let mut joints = vec![[Point3::origin(); 13]; BATCH];
        let (n, cpu) = one.install(|| {
            scorer.score_batch(&poses, &target, 300.0, &mut sums, &mut joints);
            let (start, cpu0) = (Instant::now(), cpu_seconds());
            let mut n = 0usize;
            while start.elapsed().as_secs_f64() < seconds {
                scorer.score_batch(&poses, &target, 300.0, &mut sums, &mut joints);
                n += BATCH;
            }
            (n, cpu_seconds() - cpu0)
        });
        std::hint::black_box(&sums);
        println!(
            "| {w}x{h} | {:.1} | {:.0} |",
            1e6 * cpu / n as f64,
            n as f64 / cpu
        );
    }
}
