//! `avatar demo`: the whole pipeline on the built-in synthetic person, from a simulated scan to
//! tracked poses scored against the truth, and `report.html`, the page a user looks at.
//!
//! Every stage calls the same library function its subcommand does and writes the same files
//! into the demo folder, so the folder doubles as a worked example of the command line. The
//! report is rewritten after each stage: when one fails, the page shows the stages that ran and
//! the error of the one that did not.

pub mod report;

use crate::body::Model;
use crate::body::human::Pose;
use crate::body::motion::Procedural;
use crate::geom::Calibration;
use crate::io::sequence::{ScanFolder, Sequence};
use crate::mesh::closest::TriangleIndex;
use crate::mesh::distance::{sample_surface, summary};
use crate::mesh::{Aabb, Mesh};
use crate::render::BatchRenderer;
use crate::render::snapshot::{self, Snapshot};
use anyhow::{Context, Result, anyhow};
use nalgebra::{Matrix4, Point3};
use report::{Figure, Report, Section};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the demo runs on, and how hard it works.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The person: a preset (M1, F1, M2, F2), P, a MakeHuman body or a rigged model file, as
    /// `avatar synth` takes it.
    pub person: String,
    /// A built-in motion (walk, squat, ...) or a BVH file.
    pub motion: String,
    /// The rig template; `None` picks another preset's body than the person's, so that the fit
    /// has work to do.
    pub template: Option<String>,
    pub scan_frames: usize,
    /// Frames of the sequence to render and track.
    pub frames: usize,
    /// Triangles of the tracking model.
    pub faces: usize,
    pub particles: usize,
    pub generations: usize,
    /// Tracked frames shown in the report's strip.
    pub strip: usize,
    pub seed: u64,
    /// Write into a demo folder that already holds files.
    pub overwrite: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            person: "M1".into(),
            motion: "walk".into(),
            template: None,
            scan_frames: 30,
            frames: 150,
            faces: crate::decimate::DEFAULT_FACES,
            particles: 64,
            generations: 64,
            strip: 6,
            seed: 1,
            overwrite: false,
        }
    }
}

impl DemoOptions {
    /// The template a preset person is rigged with: the next preset's body (M1 -> F1 -> M2 ->
    /// F2 -> M1); `builtin` (M1's measurements) for anyone else.
    pub fn template_spec(&self) -> String {
        if let Some(t) = &self.template {
            return t.clone();
        }
        const CYCLE: [&str; 4] = ["M1", "F1", "M2", "F2"];
        match CYCLE
            .iter()
            .position(|p| p.eq_ignore_ascii_case(&self.person))
        {
            Some(i) => format!("builtin:{}", CYCLE[(i + 1) % CYCLE.len()]),
            None => "builtin".into(),
        }
    }

    fn validate(&self) -> Result<()> {
        if self.scan_frames == 0 {
            crate::bail_input!("--scan-frames must be at least 1");
        }
        if self.frames < 2 {
            crate::bail_input!("--frames must be at least 2");
        }
        if self.faces < 100 {
            crate::bail_input!(
                "--faces {} is too few for a body (at least 100)",
                self.faces
            );
        }
        if self.particles == 0 || self.generations == 0 {
            crate::bail_input!("--particles and --generations must be at least 1");
        }
        if let crate::synth::seq::MotionSource::Bvh(path) =
            crate::synth::seq::MotionSource::parse(&self.motion)?
            && !path.is_file()
        {
            crate::bail_input!("{}: no such motion file", path.display());
        }
        Ok(())
    }
}

/// What the demo tells the user at the end.
#[derive(Debug, Clone)]
pub struct DemoSummary {
    pub report: PathBuf,
    pub delta_mm: f64,
    pub accuracy_at_100mm: f64,
    /// (stage, seconds), in order.
    pub stages: Vec<(String, f64)>,
}

/// What the demo says while it works.
#[derive(Debug, Clone, Copy)]
pub enum Progress<'a> {
    /// A stage starts.
    Stage(&'a str),
    /// Within the current stage: `done` of `total` steps (frames).
    Step { done: usize, total: usize },
    /// A stage finished in `seconds`; `line` says what it made.
    Done {
        stage: &'a str,
        seconds: f64,
        line: &'a str,
    },
}

/// The files of a demo folder.
pub struct Layout {
    pub dir: PathBuf,
}

impl Layout {
    pub fn scan_dir(&self) -> PathBuf {
        self.dir.join("scan")
    }
    pub fn scan_ply(&self) -> PathBuf {
        self.dir.join("person.ply")
    }
    pub fn rigged(&self) -> PathBuf {
        self.dir.join("person.glb")
    }
    pub fn model(&self) -> PathBuf {
        self.dir.join("person.tri")
    }
    pub fn seq_dir(&self) -> PathBuf {
        self.dir.join("seq")
    }
    pub fn track_dir(&self) -> PathBuf {
        self.dir.join("track")
    }
    pub fn report(&self) -> PathBuf {
        self.dir.join("report.html")
    }
    /// The tracked motion as `avatar export` writes it.
    pub fn motion_bvh(&self) -> PathBuf {
        self.dir.join("motion.bvh")
    }
    pub fn motion_glb(&self) -> PathBuf {
        self.dir.join("motion.glb")
    }
}

/// Runs the chain into `dir` and writes `dir/report.html`. On a stage's failure the report of
/// the stages that ran is written and the error names the stage.
pub fn run(
    dir: &Path,
    options: &DemoOptions,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<DemoSummary> {
    options.validate()?;
    let mut options = options.clone();
    options.overwrite |= prepare_folder(dir, options.overwrite)?;
    let options = &options;
    let layout = Layout {
        dir: dir.to_path_buf(),
    };
    let mut demo = Demo {
        layout,
        options: options.clone(),
        report: Report::new(options, &options.template_spec()),
        progress,
    };
    let outcome = demo.chain();
    let report_path = demo.layout.report();
    match outcome {
        Ok(eval) => {
            demo.report.write(&report_path)?;
            Ok(DemoSummary {
                report: report_path,
                delta_mm: eval.delta_mm,
                accuracy_at_100mm: eval.accuracy_at(100.0),
                stages: demo
                    .report
                    .stages
                    .iter()
                    .map(|s| (s.name.clone(), s.seconds))
                    .collect(),
            })
        }
        Err((stage, err)) => {
            demo.report.fail(&stage, &format!("{err:#}"));
            let written = demo.report.write(&report_path);
            let err = err.context(format!("demo stage `{stage}` failed"));
            match written {
                Ok(()) => Err(err.context(format!(
                    "the report of the stages that ran is {}",
                    report_path.display()
                ))),
                Err(w) => Err(err.context(format!("and the report was not written: {w:#}"))),
            }
        }
    }
}

/// Joints by name, as `groundTruthJoints.csv` lists them.
type NamedJoints = Vec<(String, Point3<f32>)>;

/// The filmed body's surface and joints moved into the scan's avatar frame, where the scan's
/// mesh is: the truth the scan is scored against.
fn truth_in_avatar_frame(
    folder: &ScanFolder,
    r: &crate::scan::ScanReport,
) -> Result<(Mesh, NamedJoints)> {
    let camera_from_avatar = Matrix4::from_row_slice(&r.avatar_to_view0_camera);
    let avatar_from_camera = camera_from_avatar
        .try_inverse()
        .ok_or_else(|| anyhow!("the scan's avatar-to-camera transform is singular"))?;
    let truth_path = folder
        .ground_truth_ply()
        .ok_or_else(|| anyhow!("{}: no groundTruth.ply", folder.dir.display()))?;
    let mut truth = crate::io::model::load(&truth_path)?.mesh;
    transform(&mut truth, &avatar_from_camera);
    let truth_joints = folder
        .ground_truth_joints()?
        .unwrap_or_default()
        .into_iter()
        .map(|(n, p)| (n, avatar_from_camera.transform_point(&p)))
        .collect();
    Ok((truth, truth_joints))
}

/// The true surface (grey) beside the scan, from the front and the left, in one frame.
fn scan_figures(truth: &Mesh, mesh: &Mesh) -> Result<Vec<Figure>> {
    let frame = union_bounds(&[mesh, truth])?;
    let mut figures = Vec::new();
    for (yaw, side) in [(0.0, "front"), (90.0, "left side")] {
        let shot = Snapshot {
            yaw_deg: yaw,
            ..Snapshot::default()
        };
        figures.push(Figure::png(
            &snapshot::snapshot(truth, &frame, &Snapshot { grey: true, ..shot })?,
            &format!("true surface, {side}"),
        )?);
        figures.push(Figure::png(
            &snapshot::snapshot(mesh, &frame, &shot)?,
            &format!("avatar scan, {side}"),
        )?);
    }
    Ok(figures)
}

/// Refuses a folder with files in it, unless asked to overwrite or it is an earlier demo's
/// (it has a report.html): running the README's command twice just runs it again. Returns
/// whether earlier files will be replaced.
fn prepare_folder(dir: &Path, overwrite: bool) -> Result<bool> {
    if dir.exists() {
        if !dir.is_dir() {
            crate::bail_input!("{}: exists and is not a folder", dir.display());
        }
        let non_empty = std::fs::read_dir(dir)
            .with_context(|| format!("cannot list {}", dir.display()))?
            .next()
            .is_some();
        let earlier_demo = dir.join("report.html").is_file();
        if non_empty && !overwrite && !earlier_demo {
            crate::bail_input!(
                "{}: the folder holds files already (give another folder, or --force to overwrite the demo's files in it)",
                dir.display()
            );
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir.join("report.html").is_file())
}

type StageResult<T> = std::result::Result<T, (String, anyhow::Error)>;

struct Demo<'a> {
    layout: Layout,
    options: DemoOptions,
    report: Report,
    progress: &'a (dyn Fn(Progress) + Sync),
}

/// What the scan stage hands on.
struct Scanned {
    mesh: Mesh,
    /// The filmed body's evaluation joints by name, in the avatar frame (the scan's frame).
    truth_joints: Vec<(String, nalgebra::Point3<f32>)>,
}

impl Demo<'_> {
    /// Runs one stage: times it, reports it, keeps the report on disk current.
    fn stage<T>(
        &mut self,
        name: &str,
        body: impl FnOnce(&mut Self) -> Result<(T, String, Section)>,
    ) -> StageResult<T> {
        (self.progress)(Progress::Stage(name));
        let start = Instant::now();
        match body(self) {
            Ok((value, line, section)) => {
                let seconds = start.elapsed().as_secs_f64();
                self.report.add_stage(name, seconds, &line, section);
                (self.progress)(Progress::Done {
                    stage: name,
                    seconds,
                    line: &line,
                });
                // A report that cannot be written now will not be written at the end either.
                self.report
                    .write(&self.layout.report())
                    .map_err(|e| (name.to_string(), e))?;
                Ok(value)
            }
            Err(e) => Err((name.to_string(), e)),
        }
    }

    fn step(&self) -> impl Fn(usize, usize) + Sync + '_ {
        move |done, total| (self.progress)(Progress::Step { done, total })
    }

    fn chain(&mut self) -> StageResult<crate::eval::Evaluation> {
        let person = self.stage("load the person", |d| d.load_person())?;
        self.stage("synth scan", |d| d.synth_scan(&person))?;
        let scanned = self.stage("scan", |d| d.scan())?;
        let rigged = self.stage("rig", |d| d.rig(&scanned))?;
        self.stage("decimate", |d| d.decimate(&rigged))?;
        self.stage("synth seq", |d| d.synth_seq(&person))?;
        self.stage("track", |d| d.track())?;
        self.stage("eval", |d| d.eval())
    }

    fn load_person(&mut self) -> Result<(Model, String, Section)> {
        let model = crate::synth::person_model(&self.options.person)?;
        let line = format!(
            "{}: {} vertices, {} triangles",
            self.options.person,
            model.mesh.vertex_count(),
            model.mesh.triangle_count()
        );
        Ok((model, line, Section::hidden()))
    }

    fn synth_scan(&mut self, person: &Model) -> Result<((), String, Section)> {
        let options = crate::synth::scan::ScanOptions {
            frames_per_view: self.options.scan_frames,
            seed: self.options.seed,
            overwrite: self.options.overwrite,
            ..Default::default()
        };
        let r = crate::synth::scan::write_scan(
            person,
            &self.layout.scan_dir(),
            &Calibration::default(),
            &options,
            &self.step(),
        )?;
        let line = format!(
            "4 views x {} frames of {} turning 90 degrees, camera {:.2} m away",
            r.frames / 4,
            self.options.person,
            r.distance_mm / 1000.0
        );
        Ok(((), line, Section::hidden()))
    }

    fn scan(&mut self) -> Result<(Scanned, String, Section)> {
        let folder = ScanFolder::open(&self.layout.scan_dir())?;
        let (mesh, r) =
            crate::scan::reconstruct(&folder, &crate::scan::ScanOptions::default(), &|_| {})?;
        crate::io::model::save(&self.layout.scan_ply(), &Model::unrigged(mesh.clone()))?;
        let json = serde_json::to_string_pretty(&r)?;
        crate::io::atomic::write_bytes(
            &self.layout.scan_ply().with_extension("scan.json"),
            json.as_bytes(),
        )?;
        let (truth, truth_joints) = truth_in_avatar_frame(&folder, &r)?;

        // Chamfer distance both ways, on points spread evenly over each surface.
        let (to_truth, to_scan) = rayon::join(
            || TriangleIndex::of_mesh(&truth).distances(&sample_surface(&mesh, 4.0)),
            || TriangleIndex::of_mesh(&mesh).distances(&sample_surface(&truth, 4.0)),
        );
        let (a_mean, a_p95) = summary(to_truth);
        let (b_mean, b_p95) = summary(to_scan);
        let watertight = mesh.topology().is_watertight_manifold();
        let figures = scan_figures(&truth, &mesh)?;
        let mut rows = vec![
            vec![
                "scan to true surface (mm)".into(),
                format!("{a_mean:.2} mean, {a_p95:.2} p95"),
            ],
            vec![
                "true surface to scan (mm)".into(),
                format!("{b_mean:.2} mean, {b_p95:.2} p95"),
            ],
            vec![
                "Chamfer distance (mm, mean of both ways)".into(),
                format!("{:.2}", 0.5 * (a_mean + b_mean)),
            ],
            vec![
                "surface".into(),
                format!(
                    "{} vertices, {} triangles, {}",
                    r.vertices,
                    r.triangles,
                    if watertight {
                        "watertight manifold"
                    } else {
                        "NOT watertight"
                    }
                ),
            ],
        ];
        for v in &r.views {
            rows.push(vec![
                format!("view {}", v.view),
                format!(
                    "turn {:.2} deg (true {:.0}), ICP RMS {:.2} mm, {}",
                    v.turn_deg,
                    90.0 * v.view as f32,
                    v.icp_rms_mm,
                    if v.fused { "fused" } else { "not fused" }
                ),
            ]);
        }
        let section = Section::new("scan", "Scan: four views fused into one surface")
            .text("The four T-pose views, fused by TSDF integration with ICP between the views and closed by a Poisson-style solve, against the body that was filmed (grey). The Chamfer distance is measured on points spread evenly over both surfaces.")
            .figures(figures)
            .table(&["", ""], rows);
        let line = format!(
            "{} triangles, Chamfer {:.2} mm (scan to truth {a_mean:.2}, truth to scan {b_mean:.2})",
            r.triangles,
            0.5 * (a_mean + b_mean)
        );
        for w in &r.warnings {
            self.report.warn(&format!("scan: {w}"));
        }
        Ok((Scanned { mesh, truth_joints }, line, section))
    }

    fn rig(&mut self, scanned: &Scanned) -> Result<(Model, String, Section)> {
        let spec = self.options.template_spec();
        let template = crate::rig::Template::from_spec(&spec)?;
        let rigged = crate::rig::rig(&scanned.mesh, &template, &crate::rig::RigOptions::default())?;
        crate::io::model::save(&self.layout.rigged(), &rigged.model)?;
        crate::io::ground_truth::write_named_joints(
            &crate::rig::joints_path(&self.layout.rigged()),
            &rigged.eval_joints(),
        )?;
        for w in &rigged.report.warnings {
            self.report.warn(&format!("rig: {w}"));
        }
        // The joints against the filmed body's, in the avatar frame.
        let mut rows = Vec::new();
        let mut errors = Vec::new();
        for (name, p) in rigged.eval_joints() {
            if let Some((_, t)) = scanned.truth_joints.iter().find(|(n, _)| *n == name) {
                let e = (p - t).norm();
                errors.push(e);
                rows.push(vec![name.clone(), format!("{e:.1}")]);
            }
        }
        let mean = errors.iter().sum::<f32>() / errors.len().max(1) as f32;
        let worst = errors.iter().copied().fold(0.0f32, f32::max);

        let poses = showcase_poses(&rigged.model)?;
        let mut renderer = BatchRenderer::new(&rigged.model)?;
        let mut posed = Vec::new();
        let mut meshes = Vec::new();
        for (pose, _, _) in &poses {
            renderer.posed_vertices(pose, &mut posed);
            let mut m = rigged.model.mesh.clone();
            m.positions.clone_from(&posed);
            m.normals = None;
            meshes.push(m);
        }
        let frame = union_bounds(&meshes.iter().collect::<Vec<_>>())?;
        let mut figures = Vec::new();
        for (m, (_, name, yaw)) in meshes.iter().zip(&poses) {
            figures.push(Figure::png(
                &snapshot::snapshot(
                    m,
                    &frame,
                    &Snapshot {
                        yaw_deg: *yaw,
                        ..Snapshot::default()
                    },
                )?,
                name,
            )?);
        }
        let r = &rigged.report;
        let section = Section::new("rig", "Rig: the template's skeleton and skin weights carried onto the scan")
            .text(&format!(
                "Template {spec}, fitted to the scan ({:.2} mm mean scan-to-fit distance), its 21 joints and 4 skin weights a vertex carried over. The rigged scan posed with its own weights:",
                r.scan_to_fit_mm.0
            ))
            .figures(figures)
            .text(&format!(
                "Joint placement against the filmed body's joints: {mean:.1} mm mean, {worst:.1} mm worst joint (the 13 evaluation joints, mm):"
            ))
            .table(&["joint", "error (mm)"], rows);
        let line = format!(
            "template {spec}: joints {mean:.1} mm mean, {worst:.1} mm worst; fit {:.2} mm",
            r.scan_to_fit_mm.0
        );
        Ok((rigged.model, line, section))
    }

    fn decimate(&mut self, rigged: &Model) -> Result<((), String, Section)> {
        let options = crate::decimate::Options {
            target: crate::decimate::Target::Triangles(self.options.faces),
            ..Default::default()
        };
        let t = Instant::now();
        let (small, r) = crate::decimate::simplify(rigged, &options)?;
        let seconds = t.elapsed().as_secs_f64();
        crate::io::model::save(&self.layout.model(), &small)?;
        let frame = union_bounds(&[&rigged.mesh])?;
        let figures = vec![
            Figure::png(
                &snapshot::snapshot(
                    &rigged.mesh,
                    &frame,
                    &Snapshot {
                        grey: true,
                        ..Snapshot::default()
                    },
                )?,
                &format!("rigged scan, {} triangles", r.input_triangles),
            )?,
            Figure::png(
                &snapshot::snapshot(
                    &small.mesh,
                    &frame,
                    &Snapshot {
                        grey: true,
                        flat: true,
                        ..Snapshot::default()
                    },
                )?,
                &format!("tracking model, {} triangles", r.output_triangles),
            )?,
        ];
        let section = Section::new("decimate", "Decimate: the compact tracking model")
            .text(&format!(
                "Quadric edge collapse from {} to {} triangles in {seconds:.2} s (largest collapse error {:.2} mm), skin weights merged; the tracker renders this model thousands of times a frame. Written as {}.",
                r.input_triangles,
                r.output_triangles,
                r.max_error_mm,
                self.layout.model().display()
            ))
            .figures(figures);
        let line = format!(
            "{} -> {} triangles in {seconds:.2} s",
            r.input_triangles, r.output_triangles
        );
        Ok(((), line, section))
    }

    fn synth_seq(&mut self, person: &Model) -> Result<((), String, Section)> {
        use crate::synth::seq::{MotionSource, SeqOptions, motion_poses, write_sequence};
        let options = SeqOptions {
            frames: Some(self.options.frames),
            seed: self.options.seed,
            overwrite: self.options.overwrite,
            ..SeqOptions::default()
        };
        let source = MotionSource::parse(&self.options.motion)?;
        let (motion, notes) = motion_poses(person, &source, &options)?;
        let r = write_sequence(
            person,
            &motion,
            &self.layout.seq_dir(),
            &Calibration::default(),
            &options,
            &self.step(),
        )?;
        for n in notes {
            self.report.warn(&format!("synth seq: {n}"));
        }
        let line = format!(
            "{} frames of {} at {} fps, {:.2}-{:.2} m from the camera",
            r.frames,
            self.options.motion,
            options.fps,
            r.distance_range_mm.0 / 1000.0,
            r.distance_range_mm.1 / 1000.0
        );
        Ok(((), line, Section::hidden()))
    }

    fn track(&mut self) -> Result<((), String, Section)> {
        use crate::track::run::{RunOptions, run};
        let model = crate::io::model::load(&self.layout.model())?;
        let seq = Sequence::open(&self.layout.seq_dir())?;
        let options = crate::track::TrackOptions {
            pso: crate::track::PsoOptions {
                particles: self.options.particles,
                generations: self.options.generations,
                ..Default::default()
            },
            seed: self.options.seed,
            ..Default::default()
        };
        let every = (seq.len() / self.options.strip.max(1)).max(1);
        let run_options = RunOptions {
            log: self.options.strip > 0,
            log_every: every,
            ..RunOptions::default()
        };
        let mut s = {
            let step = self.step();
            run(
                &seq,
                &model,
                &options,
                &run_options,
                &self.layout.track_dir(),
                &|done, total, _| step(done, total),
            )?
        };
        // The summary's Δ, as `avatar track` scores it: the tracker leaves that to `eval`.
        s.score(&self.layout.track_dir(), |run, truth| {
            let ev = crate::eval::compare(run, truth).ok()?;
            Some(crate::track::run::TruthScore {
                delta_mm: ev.delta_mm,
                accuracy_at_100mm: ev.accuracy_at(100.0),
                coverage: ev.coverage,
            })
        })?;
        for w in &s.warnings {
            self.report.warn(&format!("track: {w}"));
        }
        // The motion for other tools, as `avatar export` writes it.
        let rig = model
            .rig
            .as_ref()
            .context("the tracking model has no rig")?;
        let fps = crate::synth::seq::SeqOptions::default().fps;
        crate::export::bvh::export_run(
            &self.layout.track_dir(),
            &rig.skeleton,
            fps,
            &self.layout.motion_bvh(),
        )?;
        crate::export::gltf::export_run(
            &self.layout.track_dir(),
            &model,
            fps,
            &self.layout.motion_glb(),
        )?;
        let mut figures = Vec::new();
        for i in (0..seq.len()).step_by(every).take(self.options.strip) {
            let stem = &seq.stems()[i];
            let path = self
                .layout
                .track_dir()
                .join("log")
                .join(format!("{stem}.svg"));
            if let Ok(svg) = std::fs::read_to_string(&path) {
                figures.push(Figure::svg(&svg, &format!("frame {stem}")));
            }
        }
        let section = Section::new("track", "Track: the pose in every frame")
            .text(&format!(
                "{} of {} frames tracked at {:.1} fps ({} particles x {} generations, {} tiles, {}-triangle model), {} (re)initialisation(s) from the detections. Each frame: the colour image, the 2D detections (dots), the estimate (green), the ground truth (dashed blue) and the box B the depth term compares in (dashed yellow).",
                s.tracked,
                s.frames,
                s.fps,
                s.particles,
                s.generations,
                s.tile,
                s.model_triangles,
                s.initialisations
            ))
            .figures(figures)
            .links(&[
                ("motion.bvh", "the motion as BVH (Blender: import with scale 0.001)"),
                ("motion.glb", "the avatar with the motion as a glTF animation"),
            ]);
        let line = format!(
            "{} of {} frames at {:.1} fps ({} x {})",
            s.tracked, s.frames, s.fps, s.particles, s.generations
        );
        Ok(((), line, section))
    }

    fn eval(&mut self) -> Result<(crate::eval::Evaluation, String, Section)> {
        use crate::io::ground_truth::read;
        let run = read(&self.layout.track_dir().join("joints.csv"))?;
        let truth = read(&self.layout.seq_dir().join("groundTruth.csv"))?;
        let ev = crate::eval::compare(&run, &truth)?;
        let plot = crate::eval::svg::accuracy_plot(&[("demo", &ev)]);
        crate::io::atomic::write_bytes(&self.layout.dir.join("accuracy.svg"), plot.as_bytes())?;
        let rows = ev
            .per_joint
            .iter()
            .map(|j| {
                vec![
                    j.joint.to_string(),
                    format!("{:.1}", j.mean_mm),
                    format!("{:.1}", j.p95_mm),
                ]
            })
            .collect();
        let headline: Vec<String> = ev
            .headline()
            .iter()
            .map(|(t, a)| format!("A({t:.0} mm) = {:.1}%", 100.0 * a))
            .collect();
        let section = Section::new("eval", "Accuracy against the ground truth")
            .text(&format!(
                "Δ = {:.1} mm, the mean distance between tracked and true joints over all {} frames of the ground truth and the 13 evaluation joints (coverage {:.1}%: the share the tracker reported itself; the rest score its last estimate); {}. The method reports 67-76 mm on its own synthetic sequences.",
                ev.delta_mm,
                ev.frames_matched + ev.frames_missing_in_run,
                100.0 * ev.coverage,
                headline.join(", ")
            ))
            .figures(vec![Figure::svg(&plot, "A(t): share of joints within t mm")])
            .table(&["joint", "mean (mm)", "p95 (mm)"], rows);
        self.report.delta_mm = Some(ev.delta_mm);
        let line = format!(
            "Δ {:.1} mm (coverage {:.1}%), {:.1}% of joints within 100 mm",
            ev.delta_mm,
            100.0 * ev.coverage,
            100.0 * ev.accuracy_at(100.0)
        );
        Ok((ev, line, section))
    }
}

/// Poses of the built-in motions at their fullest, standing at the origin: (pose, name, the
/// turn it is best seen from in degrees).
fn showcase_poses(model: &Model) -> Result<Vec<(Pose, String, f32)>> {
    let rig = model
        .rig
        .as_ref()
        .ok_or_else(|| anyhow!("the model has no rig"))?;
    let pick = |m: Procedural, frame: usize| -> Result<Pose> {
        let seq = m.generate(&rig.skeleton, frame + 1)?;
        seq.poses
            .last()
            .cloned()
            .ok_or_else(|| anyhow!("no pose generated"))
    };
    Ok(vec![
        (pick(Procedural::ArmRaise, 0)?, "relaxed".into(), 20.0),
        (pick(Procedural::WalkInPlace, 8)?, "walking".into(), 70.0),
        (pick(Procedural::Squat, 37)?, "squatting".into(), 50.0),
        (
            pick(Procedural::JumpingJack, 18)?,
            "jumping jack".into(),
            0.0,
        ),
    ])
}

fn transform(mesh: &mut Mesh, m: &Matrix4<f32>) {
    for p in &mut mesh.positions {
        *p = m.transform_point(p);
    }
    mesh.normals = None;
}

fn union_bounds(meshes: &[&Mesh]) -> Result<Aabb> {
    snapshot::union(meshes.iter().filter_map(|m| m.bounds()))
        .ok_or_else(|| anyhow!("nothing to picture: empty meshes"))
}
