//! The GPU path (wgpu) against the CPU renderer: the same 64 hypotheses give the same depth per
//! pixel and the same scores, and `track --device gpu` gives the same poses as `--device cpu`.
//! On CI this runs on Mesa's lavapipe (no GPU); locally it skips with a message when wgpu finds
//! no adapter at all.

mod common;

use avatar::body::Model;
use avatar::body::builtin::Preset;
use avatar::body::human::Pose;
use avatar::body::motion::Procedural;
use avatar::body::pose::ANGLE_LIMITS;
use avatar::body::skinning::Blend;
use avatar::io::sequence::Sequence;
use avatar::render::gpu::{GpuContext, GpuRenderer, quiet_headless_probe};
use avatar::render::{BatchRenderer, EvalJoints};
use avatar::track::objective::{CpuScorer, DepthScorer, DepthSums};
use avatar::track::observation::DepthTarget;
use avatar::track::run::{RunOptions, run};
use avatar::track::{Device, GpuScorer, PsoOptions, TrackOptions, Weights};
use common::tracking::Filming;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::Once;

/// The GPU, or None (with a message) where none exists; on CI a missing adapter fails.
///
/// note: the first call keeps this process's probes as quiet as the binary's
/// ([`quiet_headless_probe`]): without it, Mesa prints its XDG_RUNTIME_DIR error on a machine
/// without a display at every probe, and the test output reads as if something failed.
fn gpu() -> Option<GpuContext> {
    static QUIET: Once = Once::new();
    // SAFETY: every test here probes the GPU only after this call, and `Once` holds back the
    // others until the variable is set, so no thread is in the loader's or Mesa's `getenv`;
    // the other threads read the environment through std alone, which locks it against this.
    QUIET.call_once(|| unsafe { quiet_headless_probe() });
    match GpuContext::new() {
        Ok(ctx) => {
            println!("GPU: {}", ctx.describe());
            Some(ctx)
        }
        Err(e) => {
            if std::env::var_os("CI").is_some() {
                panic!(
                    "no GPU adapter on CI ({e:#}): .ci/run installs lavapipe (libvulkan1 \
                     mesa-vulkan-drivers)"
                );
            }
            println!("skipping the GPU tests: {e:#}");
            None
        }
    }
}

fn bodies() -> &'static (Model, Model) {
    common::tracking::bodies(Preset::F2)
}

/// `exact`: no sensor noise and a detector without noise, misses, swaps or outliers, so that
/// the swarm's own noise (how far two seeds' Δ differ) is small.
fn write_walk(path: &Path, frames: usize, exact: bool) {
    let how = Filming {
        seed: 4,
        clean: exact,
        exact_detector: exact,
    };
    common::tracking::write_seq(&bodies().0, path, Procedural::WalkInPlace, frames, how);
}

/// Frame 0 of a noisy walk as the tracker's depth target around the true pose, and that pose.
fn frame_target(dir: &Path) -> (DepthTarget, Pose) {
    let path = dir.join("one");
    write_walk(&path, 1, false);
    let seq = Sequence::open(&path).unwrap();
    let truth = common::tracking::true_poses(&path)[0];
    let target = common::tracking::target_around(&seq, 0, &bodies().1, &truth);
    (target, truth)
}

/// 64 hypotheses around the truth, as a swarm spreads: the truth itself, then angles up to
/// 0.4 rad and the root up to 60 mm off, inside the limits.
fn hypotheses(truth: &Pose) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..64)
        .map(|i| {
            let mut p = *truth;
            if i > 0 {
                for (a, (lo, hi)) in p.angles.iter_mut().zip(ANGLE_LIMITS) {
                    *a = (*a + rng.random_range(-0.4..0.4)).clamp(lo, hi);
                }
                for k in 0..3 {
                    p.root_mm[k] += rng.random_range(-60.0..60.0);
                }
            }
            p
        })
        .collect()
}

#[test]
fn gpu_renders_and_scores_64_hypotheses_as_the_cpu_does() {
    let Some(ctx) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (target, truth) = frame_target(dir.path());
    let poses = hypotheses(&truth);
    let (_, small) = bodies();
    let px = target.view.pixels();

    // Depth per pixel, with the tracker's view (back faces culled) and with both faces.
    let mut cpu = BatchRenderer::new(small).unwrap().with_blend(Blend::Linear);
    let mut gpu = GpuRenderer::new(ctx, small).unwrap();
    for view in [target.view, target.view.with_backface_culling(false)] {
        let mut a = vec![0.0f32; poses.len() * px];
        let mut b = vec![0.0f32; poses.len() * px];
        cpu.render_depth_batch(&poses, &view, &mut a);
        gpu.render_depth_batch(&poses, &view, &mut b).unwrap();
        let (mut both, mut one, mut worst) = (0usize, 0usize, 0.0f32);
        let mut off = Vec::new();
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            match (*x > 0.0, *y > 0.0) {
                (true, true) => {
                    both += 1;
                    worst = worst.max((x - y).abs());
                    if (x - y).abs() > 1.0 {
                        off.push((i / px, i % px, *x, *y));
                    }
                }
                (false, false) => {}
                _ => one += 1,
            }
        }
        assert!(both > poses.len() * 200, "only {both} pixels covered");
        // Pixel centres within the rasterisers' sub-pixel precision of an edge may go either
        // way: of the body's outline (one renderer covers the pixel) or of an occluding limb
        // (both cover it, seeing different surfaces). Everywhere else depth agrees within 1 mm.
        let edges = one + off.len();
        assert!(
            (edges as f64) < 0.005 * both as f64,
            "{one} pixels covered by one renderer only and {} more than 1 mm apart (of {both}; \
             worst {worst} mm): {:?}",
            off.len(),
            &off[..off.len().min(10)]
        );
        let agreeing: Vec<f32> = a
            .iter()
            .zip(&b)
            .filter(|(x, y)| **x > 0.0 && **y > 0.0 && (*x - *y).abs() <= 1.0)
            .map(|(x, y)| (x - y).abs())
            .collect();
        let mean = agreeing.iter().sum::<f32>() / agreeing.len() as f32;
        assert!(mean < 0.05, "mean depth difference {mean} mm");
    }

    // Scores and joints through the batch interface.
    let mut cpu = CpuScorer::new(small, Blend::Linear).unwrap();
    let mut gpu = GpuScorer::new(small, Blend::Linear, GpuContext::new().unwrap()).unwrap();
    let n = poses.len();
    let (mut sa, mut sb) = (vec![DepthSums::default(); n], vec![DepthSums::default(); n]);
    let (mut ja, mut jb): (Vec<EvalJoints>, Vec<EvalJoints>) = (
        vec![[Default::default(); 13]; n],
        vec![[Default::default(); 13]; n],
    );
    cpu.score_batch(&poses, &target, 300.0, &mut sa, &mut ja);
    gpu.score_batch(&poses, &target, 300.0, &mut sb, &mut jb);
    assert_eq!(gpu.name(), "gpu", "{}", gpu.describe());
    let w = Weights::default();
    let mut worst = 0.0f64;
    for i in 0..n {
        let ea = sa[i].depth_term_mm(target.subject_pixels, &w) as f64;
        let eb = sb[i].depth_term_mm(target.subject_pixels, &w) as f64;
        worst = worst.max((ea - eb).abs() / ea.max(1e-6));
        for (p, q) in ja[i].iter().zip(&jb[i]) {
            assert!((p - q).norm() < 1e-3, "joints differ: {p} vs {q}");
        }
    }
    assert!(worst <= 0.005, "E_D differs by {:.3}%", 100.0 * worst);
    // The swarm's ranking survives: the truth is the best hypothesis on both.
    let best = |s: &[DepthSums]| {
        (0..n)
            .min_by(|&a, &b| {
                s[a].depth_term_mm(target.subject_pixels, &w)
                    .total_cmp(&s[b].depth_term_mm(target.subject_pixels, &w))
            })
            .unwrap()
    };
    assert_eq!(best(&sa), best(&sb));
    let t = gpu.timings().unwrap();
    assert_eq!((t.batches, t.hypotheses), (1, 64));
    if t.gpu_timed {
        assert!(t.gpu_render_s > 0.0 && t.gpu_score_s > 0.0, "{t:?}");
    }
}

/// The same seeds on both devices: the swarms see nearly the same scores, so their Δ differ by
/// less than the swarm's own noise (two seeds of one device differ by several mm on this short
/// sequence; the mean over two seeds halves that).
#[test]
fn track_on_the_gpu_gives_the_cpus_poses() {
    if gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let seq_path = dir.path().join("walk");
    write_walk(&seq_path, 60, true);
    let seq = Sequence::open(&seq_path).unwrap();
    let (_, small) = bodies();
    let mut mean = [0.0f64; 2];
    let mut all = Vec::new();
    for (d, device) in [Device::Cpu, Device::Gpu].into_iter().enumerate() {
        for seed in [1, 2] {
            let options = TrackOptions {
                pso: PsoOptions {
                    particles: 64,
                    generations: 64,
                    ..PsoOptions::default()
                },
                device,
                seed,
                // The mirrored arms' and the swapped start's either-or choices turn the
                // scorers' last-bit differences into different tracks (measured with them: the
                // means of two seeds 0.2 mm apart, single seeds 3.2-3.5): the scorers are
                // compared here, not those choices. So does the depth drift bar, whose
                // restarts fire on one device's track and not the other's (seed 1: 8.3 mm on
                // the CPU, 12.4 on lavapipe).
                mirror_arms: false,
                swapped_start: false,
                depth_drift_ratio: 0.0,
                ..TrackOptions::default()
            };
            let out = dir.path().join(format!("{device:?}-{seed}"));
            let s = run(
                &seq,
                small,
                &options,
                &RunOptions::default(),
                &out,
                &|_, _, _| {},
            )
            .unwrap();
            assert_eq!(s.tracked, 60);
            assert_eq!(
                s.scorer.starts_with("gpu"),
                device == Device::Gpu,
                "{}",
                s.scorer
            );
            assert_eq!(s.gpu.is_some(), device == Device::Gpu);
            let to_score = s.to_score.as_ref().unwrap();
            let delta = avatar::eval::compare(&to_score.run, &to_score.truth)
                .unwrap()
                .delta_mm;
            all.push((device, seed, delta));
            mean[d] += delta / 2.0;
        }
    }
    println!("Δ by device and seed: {all:?}");
    assert!(mean[0] < 45.0, "CPU Δ {:.2} mm", mean[0]);
    // The bound, seed by seed: the two scorers' sums differ in their last bits (f32
    // tree reductions against f64 sums), so the swarms part ways, but by no more than PSO's own
    // noise. At 64 generations that is well under 2 mm (measured 0.6-0.7 mm on seeds 1-3); at
    // 24 or 40 the same seed could differ by 3-4 mm.
    for seed in [1, 2] {
        let of = |d: Device| {
            all.iter()
                .find(|(dd, s, _)| *dd == d && *s == seed)
                .map(|x| x.2)
                .unwrap()
        };
        let (c, g) = (of(Device::Cpu), of(Device::Gpu));
        assert!(
            (c - g).abs() <= 2.0,
            "seed {seed}: Δ cpu {c:.2} vs gpu {g:.2} mm ({all:?})"
        );
    }
    assert!(
        (mean[0] - mean[1]).abs() <= 2.0,
        "mean Δ cpu {:.2} vs gpu {:.2} mm ({all:?})",
        mean[0],
        mean[1]
    );
}

/// The command line picks the scorer with `--device` and names it in its summary.
#[test]
fn the_command_line_tracks_on_the_device_it_is_told() {
    if gpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("walk");
    write_walk(&seq, 4, true);
    let model = dir.path().join("f2.tri");
    let model = model.to_str().unwrap();
    common::ok(&["decimate", "builtin:F2", "-o", model, "--faces", "1200"]);
    for (device, scorer) in [("gpu", "scorer: gpu"), ("cpu", "scorer: cpu")] {
        let out = dir.path().join(device);
        let stdout = common::ok(&[
            "track",
            seq.to_str().unwrap(),
            "--model",
            model,
            "-o",
            out.to_str().unwrap(),
            "--device",
            device,
            "--particles",
            "16",
            "--generations",
            "4",
        ]);
        assert!(stdout.contains(scorer), "--device {device}: {stdout}");
        assert!(stdout.contains("tracked 4 of 4 frames"), "{stdout}");
        assert_eq!(
            stdout.contains("GPU per batch"),
            device == "gpu",
            "{stdout}"
        );
        assert!(out.join("joints.csv").is_file());
    }
}
