//! `avatar rig`: a skinned model of a scanned person, by fitting a rigged template to the scan
//! and carrying its skeleton and skin weights over (after Feng, Casas and Shapiro 2015).
//!
//! 1. `align`: the scan's components and holes, the T-pose check, measurements at landmark
//!    heights.
//! 2. `fit`: the built-in body's measurements fitted to the scan's surface (Levenberg-Marquardt
//!    on its signed distance field), or a template file scaled onto it; then a non-rigid
//!    refinement of the template's surface onto the scan's.
//! 3. `transfer`: the joints follow the fit, every scan vertex takes the weights of its closest
//!    point on the fitted template, smoothed over the scan and normalised (4 influences);
//!    `landmarks` puts wrists and hips on the scan's own landmarks where the template's
//!    proportions are not the person's.
//!
//! See `docs/rig.md`.

pub mod align;
pub mod fit;
pub mod landmarks;
pub mod morph;
pub mod transfer;

use crate::body::builtin::{BodyField, Preset, Shape, Style};
use crate::body::human::{self, JOINT_NAMES, skeleton_from_positions};
use crate::body::makehuman::{self, Morph, Sliders};
use crate::body::pose::EVAL_JOINTS;
use crate::body::{Model, Rig};
use crate::error::InputResult;
use crate::mesh::Mesh;
use crate::mesh::closest::TriangleIndex;
use crate::mesh::distance::sample_surface;
use crate::models::{BuildBody, BuildOptions};
use anyhow::{Context, Result};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;
use transfer::{JOINTS, Weights};

/// Where `rig` writes the rest-pose evaluation joints beside its model: `person.glb` ->
/// `person.joints.csv` (the demo and the benchmarks read them there).
pub fn joints_path(output: &std::path::Path) -> std::path::PathBuf {
    output.with_extension("joints.csv")
}

/// What the scan is fitted with.
#[derive(Debug, Clone)]
pub enum Template {
    /// The built-in parametric body, starting from a preset's measurements.
    Builtin {
        name: String,
        shape: Shape,
        style: Style,
    },
    /// MakeHuman's body, its macro sliders fitted to the scan from `start` (`rig::morph`).
    MakeHuman {
        name: String,
        morph: Arc<Morph>,
        start: Sliders,
    },
    /// Any rigged model whose skeleton has the tracker's joints (by name).
    Model { name: String, model: Model },
}

impl Template {
    /// `builtin` (the built-in body from M1's measurements), `builtin:F2` (from another
    /// preset's), `builtin:P` / `builtin:P:F2` (the primitives model), `makehuman:SPEC` (the
    /// MakeHuman body, sliders fitted from SPEC's), or any model spec that `models::load_spec`
    /// reads (`file.glb`, `file.tri`).
    pub fn from_spec(spec: &str) -> Result<Template> {
        let builtin = |name: &str, preset: Preset, style: Style| Template::Builtin {
            name: name.to_string(),
            shape: preset.shape(),
            style,
        };
        if spec.eq_ignore_ascii_case("builtin") {
            return Ok(builtin("builtin:M1", Preset::M1, Style::Smooth));
        }
        if let Some(rest) = spec.strip_prefix("builtin:") {
            let (style, who) = match rest.split_once(':') {
                Some((p, who)) if p.eq_ignore_ascii_case("P") => (Style::Primitives, who),
                None if rest.eq_ignore_ascii_case("P") => (Style::Primitives, "M1"),
                _ => (Style::Smooth, rest),
            };
            let Some(preset) = Preset::parse(who) else {
                crate::bail_input!(
                    "template {spec:?}: no built-in body {rest:?} (expected builtin, \
                     builtin:M1|F1|M2|F2, builtin:P or builtin:P:<preset>)"
                );
            };
            return Ok(builtin(spec, preset, style));
        }
        if let Some(rest) = spec.strip_prefix("makehuman:") {
            let start = makehuman::parse_spec(rest)
                .with_context(|| format!("template {spec}"))
                .bad_input()?;
            let morph = Morph::from_cache().with_context(|| format!("template {spec}"))?;
            return Ok(Template::MakeHuman {
                name: spec.to_string(),
                morph: Arc::new(morph),
                start,
            });
        }
        let model = crate::models::load_spec(spec).with_context(|| format!("template {spec}"))?;
        transfer::tracker_rig(&model).with_context(|| format!("template {spec}"))?;
        Ok(Template::Model {
            name: spec.to_string(),
            model,
        })
    }

    pub fn name(&self) -> &str {
        match self {
            Template::Builtin { name, .. }
            | Template::MakeHuman { name, .. }
            | Template::Model { name, .. } => name,
        }
    }
}

/// Knobs of the rigging, with the defaults the CLI uses.
#[derive(Debug, Clone, PartialEq)]
pub struct RigOptions {
    /// Weight of the shape prior: one standard deviation from the expected measurements costs
    /// as much as this mean squared scan distance (mm^2); 0 fits the surface alone.
    pub shape_prior_mm2: f64,
    /// Spacing of the scan samples the shape fit uses, mm.
    pub fit_spacing_mm: f32,
    /// Spacing of the scan samples that pull the template in the refinement, mm.
    pub refine_spacing_mm: f32,
    /// Triangles of the fitted built-in template (its mesh carries the weights over).
    pub template_triangles: usize,
    /// Grid step of the fitted built-in template's extraction, mm.
    pub template_grid_mm: f32,
    pub embed: fit::EmbedOptions,
    pub refine: fit::RefineOptions,
    /// Rounds of neighbour averaging of the transferred weights on the scan.
    pub smoothing_passes: usize,
}

impl Default for RigOptions {
    fn default() -> Self {
        RigOptions {
            shape_prior_mm2: 2.0,
            fit_spacing_mm: 18.0,
            refine_spacing_mm: 10.0,
            template_triangles: 40_000,
            template_grid_mm: 7.0,
            embed: fit::EmbedOptions::default(),
            refine: fit::RefineOptions::default(),
            smoothing_passes: 2,
        }
    }
}

/// What the rigging measured and did, for the CLI to print.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub template: String,
    pub measurements: align::Measurements,
    /// The fitted built-in body's measurements (mm; `head_scale`, `arm_scale` and `leg_scale`
    /// are ratios); `None` for a template file.
    pub fitted: Option<BTreeMap<String, f32>>,
    /// The template's turn about +Y in the scan's frame, degrees.
    pub yaw_deg: f32,
    /// Mean distance of the scan samples to the fitted parametric surface, before refinement.
    pub shape_fit_mm: Option<f32>,
    /// Scan samples to the refined template: mean and 95th percentile, mm.
    pub scan_to_fit_mm: (f32, f32),
    /// Refined template vertices to the scan: mean and 95th percentile, mm.
    pub fit_to_scan_mm: (f32, f32),
    /// How far the limb joints and the neck were moved from the template's proportions
    /// towards the population's heights and the scan's landmarks (0: the template's, 1:
    /// `landmarks::KNEE_FROM_NARROWING`, `transfer::ANKLE_HEIGHT_ACROSS`, the wrist creases, the
    /// thighs' centres and the section rules of `landmarks`): with the built-in template from
    /// `shape_fit_mm` (`transfer::FAMILY_SHAPE_FIT_MM`), else from `scan_to_fit_mm`.
    pub knee_prior: f32,
    pub components: usize,
    pub boundary_edges: usize,
    pub warnings: Vec<String>,
    pub timings_s: BTreeMap<String, f64>,
}

/// The rigged scan and what came with it.
#[derive(Debug, Clone)]
pub struct Rigged {
    /// The scan's mesh (unchanged) with the tracker skeleton, weights and bind matrices.
    pub model: Model,
    /// Rest-pose centres of the 21 tracker joints (scan frame, mm).
    pub joints: [Point3<f32>; JOINTS],
    /// The fitted template's surface, refined onto the scan.
    pub fit: Mesh,
    pub report: Report,
}

impl Rigged {
    /// The 13 evaluation joints by name, in file order.
    pub fn eval_joints(&self) -> Vec<(String, Point3<f32>)> {
        eval_joints(&self.joints)
    }
}

/// The 13 evaluation joints of 21 tracker joints, by name, in file order.
pub fn eval_joints(joints: &[Point3<f32>; JOINTS]) -> Vec<(String, Point3<f32>)> {
    EVAL_JOINTS
        .iter()
        .map(|name| {
            let k = JOINT_NAMES
                .iter()
                .position(|n| n == name)
                .expect("evaluation joints are tracker joints");
            (name.to_string(), joints[k])
        })
        .collect()
}

fn shape_table(s: &Shape) -> BTreeMap<String, f32> {
    [
        ("height_mm", s.height_mm),
        ("shoulder_width_mm", s.shoulder_width_mm),
        ("hip_width_mm", s.hip_width_mm),
        ("chest_girth_mm", s.chest_girth_mm),
        ("waist_girth_mm", s.waist_girth_mm),
        ("belly_girth_mm", s.belly_girth_mm),
        ("upper_arm_girth_mm", s.upper_arm_girth_mm),
        ("forearm_girth_mm", s.forearm_girth_mm),
        ("thigh_girth_mm", s.thigh_girth_mm),
        ("calf_girth_mm", s.calf_girth_mm),
        ("neck_girth_mm", s.neck_girth_mm),
        ("head_scale", s.head_scale),
        ("bust_mm", s.bust_mm),
        ("arm_scale", s.arm_scale),
        ("leg_scale", s.leg_scale),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// A mean fit distance (either way) beyond which the rig is flagged: scans of people, real and
/// synthetic, inside the template's family or not, fit within about 1.5 mm.
const POOR_FIT_MM: f32 = 4.0;

/// The template in the scan's frame, before the non-rigid stages.
struct PlacedTemplate {
    positions: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
    weights: Vec<Weights>,
    joints: [Point3<f32>; JOINTS],
    colors: Option<Vec<[f32; 3]>>,
}

/// Each stage's wall time, reported as it finishes (for the CLI's progress line).
struct Laps<'p> {
    timings: BTreeMap<String, f64>,
    t: Instant,
    progress: &'p dyn Fn(&str),
}

impl<'p> Laps<'p> {
    fn start(progress: &'p dyn Fn(&str)) -> Self {
        Laps {
            timings: BTreeMap::new(),
            t: Instant::now(),
            progress,
        }
    }

    fn lap(&mut self, name: &str) {
        self.timings
            .insert(name.to_string(), self.t.elapsed().as_secs_f64());
        (self.progress)(name);
        self.t = Instant::now();
    }
}

/// The scan as the fit sees it.
struct Scanned {
    inspection: align::Inspection,
    m: align::Measurements,
    /// The scan's body triangles only: note: the fit must not be pulled onto floor or props.
    body: Mesh,
}

/// The template placed on the scan, and what placing it fitted.
struct Placement {
    placed: PlacedTemplate,
    fitted: Option<BTreeMap<String, f32>>,
    shape_fit_mm: Option<f32>,
    yaw_deg: f32,
}

/// The template's surface after the non-rigid stages, with the joints it carried along.
struct Surface {
    positions: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
    weights: Vec<Weights>,
    joints: [Point3<f32>; JOINTS],
    colors: Option<Vec<[f32; 3]>>,
}

/// Which joint rules apply, and how strongly (see `joint_rules`).
struct JointRules {
    hip_rule: landmarks::HipOffsets,
    knee_height: f32,
    ankle_height: f32,
    /// Whether the template's own family's rules apply (every template but MakeHuman's).
    own: bool,
    knee_prior: f32,
    /// The weight of `landmarks`' section rules.
    sections: f32,
}

/// The joints on the scan's landmarks, and the landmarks that were not found.
struct PlacedJoints {
    joints: [Point3<f32>; JOINTS],
    thighless: Vec<&'static str>,
    sectionless: Vec<&'static str>,
    creaseless: Vec<&'static str>,
}

/// Rigs a scan (avatar frame: mm, +Y up, facing +Z, in a T-pose) with a template.
pub fn rig(scan: &Mesh, template: &Template, options: &RigOptions) -> Result<Rigged> {
    rig_with_progress(scan, template, options, &|_| {})
}

/// [`rig`], calling `progress` with each stage's name as it finishes (for a progress line).
pub fn rig_with_progress(
    scan: &Mesh,
    template: &Template,
    options: &RigOptions,
    progress: &dyn Fn(&str),
) -> Result<Rigged> {
    let t_all = Instant::now();
    let mut laps = Laps::start(progress);
    scan.validate().context("the scan")?;
    let scanned = measure_scan(scan)?;
    laps.lap("measure");

    let scan_index = TriangleIndex::new(&scanned.body.positions, &scanned.body.triangles);
    let placement = place_template(template, options, &scanned, &scan_index, &mut laps)?;

    let pulls = sample_pulls(&scanned.body, &scan_index, options.refine_spacing_mm);
    let target = fit::ScanTarget {
        index: &scan_index,
        samples: &pulls,
    };
    laps.lap("scan index");
    let surface = fit_surface(
        placement.placed,
        target,
        scanned.m.height_mm,
        options,
        &mut laps,
    )?;
    let (joints, crotch_note) = transfer::hips_above_crotch(
        &surface.joints,
        scan,
        &scanned.inspection.body_triangles,
        scanned.m.height_mm,
    );
    let fit_index = TriangleIndex::new(&surface.positions, &surface.triangles);
    let sample_points: Vec<Point3<f32>> = pulls.iter().map(|(p, _)| *p).collect();
    let scan_to_fit = fit::distances_to(&fit_index, &sample_points);
    let fit_to_scan = fit::distances_to(&scan_index, &surface.positions);
    let rules = joint_rules(template, placement.shape_fit_mm, scan_to_fit.0);
    let placed_joints = place_joints(&joints, scan, &scanned, &rules);
    laps.lap("refine");
    let worst_fit = scan_to_fit.0.max(fit_to_scan.0);
    let warnings = rig_warnings(&scanned.inspection, crotch_note, &placed_joints, worst_fit);

    let model = transfer_to_scan(scan, &surface, &placed_joints.joints, options)?;
    laps.lap("transfer");
    let mut timings = laps.timings;
    timings.insert("total".into(), t_all.elapsed().as_secs_f64());

    let mut fit_mesh = Mesh {
        positions: surface.positions,
        triangles: surface.triangles,
        colors: surface.colors,
        ..Mesh::default()
    };
    fit_mesh.compute_normals();
    Ok(Rigged {
        model,
        joints: placed_joints.joints,
        fit: fit_mesh,
        report: Report {
            template: template.name().to_string(),
            measurements: scanned.m,
            fitted: placement.fitted,
            yaw_deg: placement.yaw_deg,
            shape_fit_mm: placement.shape_fit_mm,
            scan_to_fit_mm: scan_to_fit,
            fit_to_scan_mm: fit_to_scan,
            knee_prior: rules.knee_prior,
            components: scanned.inspection.components.len(),
            boundary_edges: scanned.inspection.boundary_edges,
            warnings,
            timings_s: timings,
        },
    })
}

/// Inspects and measures the scan, and keeps its body's triangles.
fn measure_scan(scan: &Mesh) -> Result<Scanned> {
    let inspection = align::inspect(scan)?;
    let m = align::measure(scan, &inspection)?;
    let body = Mesh {
        positions: scan.positions.clone(),
        triangles: scan
            .triangles
            .iter()
            .zip(&inspection.body_triangles)
            .filter(|(_, k)| **k)
            .map(|(t, _)| *t)
            .collect(),
        ..Mesh::default()
    };
    Ok(Scanned {
        inspection,
        m,
        body,
    })
}

/// The template, fitted or scaled, in the scan's frame.
fn place_template(
    template: &Template,
    options: &RigOptions,
    scanned: &Scanned,
    scan_index: &TriangleIndex,
    laps: &mut Laps,
) -> Result<Placement> {
    match template {
        Template::Builtin { shape, style, .. } => {
            place_builtin(shape, *style, options, scanned, laps)
        }
        Template::MakeHuman { morph, start, .. } => {
            place_makehuman(morph, start, scanned, scan_index, laps)
        }
        Template::Model { model, .. } => place_model(model, &scanned.m, laps),
    }
}

/// Fits the built-in body's measurements to the scan and builds its mesh there.
fn place_builtin(
    shape: &Shape,
    style: Style,
    options: &RigOptions,
    scanned: &Scanned,
    laps: &mut Laps,
) -> Result<Placement> {
    let m = &scanned.m;
    let samples = sample_surface(&scanned.body, options.fit_spacing_mm);
    let init = fit::initial_shape(shape, style, m)?;
    let sf = fit::fit_shape(&samples, &init, style, m, options.shape_prior_mm2)?;
    laps.lap("shape fit");
    let placed = sf.placed;
    let field = BodyField::new(&placed.shape, style)?;
    let built = field.build(&BuildOptions {
        grid_mm: options.template_grid_mm,
        triangles: Some(options.template_triangles),
    })?;
    let (tj, tw) = transfer::tracker_rig(&built)?;
    let pos = built
        .mesh
        .positions
        .iter()
        .map(|p| placed.to_scan(p))
        .collect();
    laps.lap("template mesh");
    Ok(Placement {
        placed: PlacedTemplate {
            positions: pos,
            triangles: built.mesh.triangles.clone(),
            weights: tw,
            joints: tj.map(|p| placed.to_scan(&p)),
            colors: built.mesh.colors.clone(),
        },
        fitted: Some(shape_table(&placed.shape)),
        shape_fit_mm: Some(sf.mean_distance_mm),
        yaw_deg: placed.yaw_rad.to_degrees(),
    })
}

/// Fits MakeHuman's macro sliders to the scan.
fn place_makehuman(
    morph: &Morph,
    start: &Sliders,
    scanned: &Scanned,
    scan_index: &TriangleIndex,
    laps: &mut Laps,
) -> Result<Placement> {
    let samples = sample_surface(&scanned.body, morph::SAMPLE_SPACING_MM);
    let sf = morph::fit_sliders(morph, start, &samples, scan_index, &scanned.m)?;
    laps.lap("slider fit");
    let (tj, tw) = transfer::tracker_rig(&sf.model)?;
    Ok(Placement {
        placed: PlacedTemplate {
            positions: sf.model.mesh.positions.clone(),
            triangles: sf.model.mesh.triangles.clone(),
            weights: tw,
            joints: tj,
            colors: sf.model.mesh.colors.clone(),
        },
        fitted: Some(sf.table()),
        shape_fit_mm: Some(sf.mean_distance_mm),
        yaw_deg: 0.0,
    })
}

/// Scales a template file onto the scan, axis by axis, from both bodies' measurements.
fn place_model(model: &Model, m: &align::Measurements, laps: &mut Laps) -> Result<Placement> {
    let (tj, tw) = transfer::tracker_rig(model)?;
    let ti = align::inspect(&model.mesh).context("the template")?;
    let tm = align::measure(&model.mesh, &ti).context("the template")?;
    let scale = fit::AxisScale::between(&tm, m);
    let pos = model
        .mesh
        .positions
        .iter()
        .map(|p| scale.apply(p))
        .collect();
    laps.lap("template scale");
    Ok(Placement {
        placed: PlacedTemplate {
            positions: pos,
            triangles: model.mesh.triangles.clone(),
            weights: tw,
            joints: tj.map(|p| scale.apply(&p)),
            colors: model.mesh.colors.clone(),
        },
        fitted: None,
        shape_fit_mm: None,
        yaw_deg: 0.0,
    })
}

/// Samples of the scan's body with the normals of their closest triangles (the refinement's
/// pulls).
fn sample_pulls(
    body: &Mesh,
    scan_index: &TriangleIndex,
    spacing_mm: f32,
) -> Vec<(Point3<f32>, Vector3<f32>)> {
    sample_surface(body, spacing_mm)
        .par_iter()
        .filter_map(|s| {
            let hit = scan_index.closest(s)?;
            Some((*s, scan_index.normal(hit.triangle)))
        })
        .collect()
}

/// The non-rigid refinement onto the scan: embedded deformation, then per-vertex refinement,
/// the joints carried along.
fn fit_surface(
    placed: PlacedTemplate,
    target: fit::ScanTarget,
    height_mm: f32,
    options: &RigOptions,
    laps: &mut Laps,
) -> Result<Surface> {
    let PlacedTemplate {
        mut positions,
        triangles,
        weights,
        joints,
        colors,
    } = placed;
    let (placed_positions, placed_joints) = (positions.clone(), joints);
    let joints = fit::embed(
        &mut positions,
        &triangles,
        &weights,
        &joints,
        target,
        height_mm,
        &options.embed,
    )?;
    laps.lap("embedded deformation");
    let adjacency = transfer::vertex_adjacency(positions.len(), &triangles);
    let before = positions.clone();
    fit::refine(
        &mut positions,
        &triangles,
        &adjacency,
        target,
        &options.refine,
    );
    let joints = transfer::carry_joints(&joints, &before, &positions, &weights);
    let joints = transfer::recentre_limb_joints(
        &joints,
        &placed_joints,
        &placed_positions,
        &positions,
        height_mm,
    );
    Ok(Surface {
        positions,
        triangles,
        weights,
        joints,
        colors,
    })
}

/// The template's knee, ankle, wrist and hip rules hold where its surface explains the scan;
/// elsewhere knees go to the legs' narrowing (`landmarks::KNEE_FROM_NARROWING`), ankles to the
/// population's height (`transfer::ANKLE_HEIGHT_ACROSS`), wrists to the scan's wrist creases,
/// hips to their thighs' centres and the crotch, and shoulders, wrists, ankles, elbows and the
/// neck to the scan's sections (`landmarks`). The spine is the definition every family shares.
///
/// The MakeHuman template's joints are the tracker's definitions (the import moves them there,
/// `docs/makehuman.md`), so a scan it does not explain gets those definitions' rules; every
/// other template gets the rules fitted to bodies' own joints (the spec's), and those only where
/// the fit says the body is of another family: they move joints by definition (the neck 0.0235
/// of the height above the shoulders, not the built-in 0.010), so a noisy scan of the
/// template's own family must not get them.
fn joint_rules(template: &Template, shape_fit_mm: Option<f32>, scan_to_fit_mm: f32) -> JointRules {
    let own = !matches!(template, Template::MakeHuman { .. });
    let knee_prior = if own {
        match shape_fit_mm {
            Some(sf) => transfer::family_weight_from_shape_fit(sf),
            None => transfer::family_weight(scan_to_fit_mm),
        }
    } else {
        transfer::knee_prior_weight(scan_to_fit_mm)
    };
    let (hip_rule, knee_height, ankle_height, sections) = if own {
        (
            landmarks::HIPS_OWN,
            transfer::KNEE_HEIGHT,
            transfer::ANKLE_HEIGHT_ACROSS,
            knee_prior,
        )
    } else {
        (
            landmarks::HIPS_TRACKER,
            transfer::KNEE_HEIGHT_TRACKER,
            human::ANKLE_HEIGHT,
            0.0,
        )
    };
    JointRules {
        hip_rule,
        knee_height,
        ankle_height,
        own,
        knee_prior,
        sections,
    }
}

/// Moves the joints onto the scan's landmarks by `rules`.
fn place_joints(
    joints: &[Point3<f32>; JOINTS],
    scan: &Mesh,
    scanned: &Scanned,
    rules: &JointRules,
) -> PlacedJoints {
    let m = &scanned.m;
    let body_triangles = &scanned.inspection.body_triangles;
    let knee_prior = rules.knee_prior;
    let crotch_y = (joints[human::joint_index("l_hip")].y + joints[human::joint_index("r_hip")].y)
        / 2.0
        - transfer::HIP_ABOVE_CROTCH * m.height_mm;
    let (joints, thighless) = landmarks::hips_from_thighs(
        joints,
        scan,
        body_triangles,
        crotch_y,
        m.height_mm,
        &rules.hip_rule,
        knee_prior,
    );
    let joints = transfer::ankles_to_height(
        &joints,
        m.floor_y_mm,
        m.height_mm,
        rules.ankle_height,
        knee_prior,
    );
    let joints = if rules.own {
        landmarks::knees_from_narrowing(
            &joints,
            scan,
            body_triangles,
            m.floor_y_mm,
            m.height_mm,
            knee_prior,
        )
    } else {
        transfer::knees_to_height(
            &joints,
            m.floor_y_mm,
            m.height_mm,
            rules.knee_height,
            knee_prior,
        )
    };
    let (joints, creaseless) =
        landmarks::wrists_at_crease(&joints, scan, body_triangles, m.height_mm, knee_prior);
    let (mut joints, sectionless) =
        landmarks::limbs_from_sections(&joints, scan, body_triangles, m.height_mm, rules.sections);
    human::place_spine(&mut joints, m.floor_y_mm, m.height_mm);
    landmarks::place_elbows(
        &mut joints,
        scan,
        body_triangles,
        m.height_mm,
        rules.sections,
    );
    landmarks::place_neck(
        &mut joints,
        scan,
        body_triangles,
        m.height_mm,
        rules.sections,
    );
    PlacedJoints {
        joints,
        thighless,
        sectionless,
        creaseless,
    }
}

/// The inspection's warnings, then the landmarks not found and a poor fit.
fn rig_warnings(
    inspection: &align::Inspection,
    crotch_note: Option<String>,
    placed: &PlacedJoints,
    worst_fit: f32,
) -> Vec<String> {
    let mut warnings = inspection.warnings.clone();
    warnings.extend(crotch_note);
    for side in &placed.thighless {
        warnings.push(format!(
            "no {side} thigh found below the crotch: its hip stays where the fit put it"
        ));
    }
    for joint in &placed.sectionless {
        warnings.push(format!(
            "no section of the scan found around the {joint} (a hole?): it stays where the fit \
             put it"
        ));
    }
    for side in &placed.creaseless {
        warnings.push(format!(
            "no wrist crease found on the {side} arm (a hole, or the hand missing?): its wrist \
             stays where the fit put it"
        ));
    }
    if worst_fit > POOR_FIT_MM {
        warnings.push(format!(
            "the fitted template stays {worst_fit:.1} mm from the scan on average (people fit \
             within about 1.5 mm): expect a poor rig; is this one person in a T-pose?"
        ));
    }
    warnings
}

/// The scan with the tracker skeleton at `joints` and the fitted template's weights carried
/// over.
fn transfer_to_scan(
    scan: &Mesh,
    surface: &Surface,
    joints: &[Point3<f32>; JOINTS],
    options: &RigOptions,
) -> Result<Model> {
    let dense = transfer::transfer_weights(
        scan,
        &surface.positions,
        &surface.triangles,
        &surface.weights,
        options.smoothing_passes,
    )?;
    let skeleton = skeleton_from_positions(joints);
    let model = Model {
        mesh: scan.clone(),
        rig: Some(Rig::from_rest(skeleton, transfer::to_skin(&dense))),
    };
    model.validate().context("the rigged scan")?;
    Ok(model)
}
