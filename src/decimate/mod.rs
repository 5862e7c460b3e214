//! Mesh simplification by quadric edge collapse (Garland-Heckbert), in the spirit of
//! meshoptimizer's `meshopt_simplify`: one call, plain data in and out, the achieved error
//! reported back.
//!
//! Each vertex carries the area-weighted sum of its faces' plane quadrics, plus penalty planes
//! along boundary edges so that outlines stay put. Edges are collapsed cheapest first (error
//! per unit area at the optimal placement) from a lazily updated heap; a collapse that would
//! make the surface non-manifold, close a hole, fold or make a needle of a face is skipped.
//! Large meshes are decimated in two halves on two threads first, then as one (see
//! `collapse::Work::run_split`); each half goes most of its way in passes of many collapses at
//! once, chosen by cost and made in vertex order (`collapse::Work::run_passes`). Attributes
//! (normals, colours, uvs, skin weights) are blended at the placed vertex by its parameter
//! along the collapsed edge, replayed from the collapse log after the geometry is done.
//! `docs/decimate.md` has the figures.

mod collapse;
mod error;
mod geometry;
pub mod pose;
pub use error::DecimateError;
mod quadric;
mod refine;
mod reweight;

use crate::body::{Model, Rig, SkinWeights};
use crate::mesh::Mesh;
use anyhow::Result;
use collapse::{Attributes, Decimated, Work};
use nalgebra::{Point3, Vector3};

/// The share of `Options::pose_weight` that the per-vertex pose quadrics of the first phase
/// get (`pose::pose_quadrics`); the joined phase costs each merge in the poses at the full
/// weight (`pose::PoseTerm`).
const OWN_POSE_SHARE: f64 = 0.25;

/// Largest input `simplify` takes (the working mesh indexes its face lists in 32 bits).
pub const MAX_TRIANGLES: usize = 1 << 28;

/// Triangles kept unless asked otherwise: the method's best speed/accuracy trade (about 1.2k,
/// its Figure 5.2, for a model rendered thousands of times a frame).
pub const DEFAULT_FACES: usize = 1200;

/// How far to simplify.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Stop once at most this many triangles remain (an interior collapse removes two, so the
    /// result may be one below).
    Triangles(usize),
    /// Fraction of the input's triangles to keep, 0..1.
    Ratio(f32),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    pub target: Target,
    /// Stop before the first collapse whose error (square root of the area-normalised quadric
    /// error, mm) exceeds this.
    pub max_error_mm: Option<f32>,
    /// Weight of the planes that hold boundary edges in place, relative to the surface planes
    /// (times the edge length squared, so it is scale free).
    pub boundary_weight: f32,
    /// Sample poses that a rigged model's collapses also measure the error in (0: the rest
    /// pose only); see [`pose`]. Measured on the 200k-triangle body at 2000 (docs/decimate.md):
    /// the per-vertex quadrics alone took the posed error from 1.95 to 1.37 mm, the merges
    /// costed in the poses to 1.13 mm; 16 poses did no better than 8.
    pub pose_samples: usize,
    /// Weight of the sample poses, all together, against the rest pose's: the joined phase's
    /// merges pay it in full, the first phase's per-vertex quadrics `OWN_POSE_SHARE` of it
    /// (measured at 2000 triangles: 0.5-4 within 3% of each other on the posed error, the rest
    /// error rising with it).
    pub pose_weight: f32,
    /// Every collapse strictly cheapest first, and two rounds of the final fit after a light
    /// decimation: the order this module had before its bulk went in passes (10-15% slower on
    /// large inputs, errors within a few per cent either way). The built-in bodies are built
    /// with it: they are every benchmark's ground truth, and speed work here must not move
    /// them.
    pub strict_order: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            target: Target::Ratio(0.1),
            max_error_mm: None,
            boundary_weight: 1000.0,
            pose_samples: 8,
            pose_weight: 2.0,
            strict_order: false,
        }
    }
}

/// What `simplify` achieved, for the CLI to print and tests to assert.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Report {
    pub input_triangles: usize,
    pub output_triangles: usize,
    pub collapses: usize,
    /// Largest error of an accepted collapse: square root of the quadric error normalised by the
    /// area behind it, so roughly an RMS distance to the original surface (mm). Boundary
    /// penalties inflate it where an outline had to move.
    pub max_error_mm: f32,
    /// Collapses skipped because a remaining face would flip, degenerate or become a sliver.
    pub rejected_flips: usize,
    /// Collapses skipped by the link condition (would create a non-manifold edge, close a hole or
    /// flatten a tetrahedron).
    pub rejected_topology: usize,
    /// Edges of the input used by three or more triangles; their vertices were left alone.
    pub input_non_manifold_edges: usize,
    /// Edges of the input used by one triangle (zero for a closed surface).
    pub input_boundary_edges: usize,
    pub notes: Vec<String>,
}

impl Target {
    fn triangles(self, input: usize) -> Result<usize, DecimateError> {
        match self {
            Target::Triangles(n) => Ok(n),
            Target::Ratio(r) => {
                if !(r.is_finite() && r >= 0.0) {
                    return Err(DecimateError::BadOption {
                        option: "target ratio",
                        value: r,
                    });
                }
                Ok((f64::from(r) * input as f64).round() as usize)
            }
        }
    }
}

/// Simplifies `model` towards `options.target`, keeping a watertight manifold watertight and
/// manifold, boundaries in place and the rig valid. Deterministic: the same input gives the same
/// output. Errors on an invalid model (non-finite values, indices out of range), an empty mesh
/// or nonsensical options.
pub fn simplify(model: &Model, options: &Options) -> Result<(Model, Report), DecimateError> {
    model.validate().map_err(DecimateError::InvalidModel)?;
    let mesh = &model.mesh;
    let input = mesh.triangle_count();
    if input == 0 {
        return Err(DecimateError::EmptyMesh);
    }
    let target = check_options(options, input)?;
    let mut report = Report {
        input_triangles: input,
        ..Report::default()
    };
    if target >= input {
        report.output_triangles = input;
        let topology = mesh.topology();
        report.input_non_manifold_edges = topology.non_manifold_edges;
        report.input_boundary_edges = topology.boundary_edges;
        report.notes.push(format!(
            "target of {target} triangles is not below the input's {input}: returned unchanged"
        ));
        return Ok((model.clone(), report));
    }
    let tris = distinct_triangles(mesh, &mut report)?;
    // Work relative to the centre so that the quadrics' constant terms stay small.
    let centre = mesh
        .bounds()
        .map(|b| nalgebra::center(&b.min, &b.max).cast::<f64>())
        .unwrap_or_else(Point3::origin);
    let input_pos: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|p| {
            let d = p.cast::<f64>() - centre;
            [d.x, d.y, d.z]
        })
        .collect();
    let input_tris = tris.clone();
    let (mut work, stats) = Work::new(input_pos.clone(), tris, f64::from(options.boundary_weight));
    report.input_non_manifold_edges = stats.non_manifold_edges;
    report.input_boundary_edges = stats.boundary_edges;
    if stats.non_manifold_edges > 0 {
        report.notes.push(format!(
            "the input is not manifold: {} edges are shared by three or more triangles; their \
             vertices were kept in place",
            stats.non_manifold_edges
        ));
    }
    let pose_input =
        add_pose_quadrics(model, options, centre, &input_tris, &mut work, &mut report)?;

    let max_error_sq = options.max_error_mm.map(|e| f64::from(e) * f64::from(e));
    let mut attrs = attributes_of(model);
    let outcome = work.run_split(
        target,
        max_error_sq,
        &mut attrs,
        !options.strict_order,
        pose_input.as_ref(),
    );
    report.collapses = outcome.collapses;
    report.max_error_mm = outcome.max_error_sq.sqrt() as f32;
    report.rejected_flips = outcome.rejected_flips;
    report.rejected_topology = outcome.rejected_topology;
    report.output_triangles = work.live_triangles();
    let owner = (outcome.collapses > 0).then(|| {
        let owner = collapse::owners(work.vertex_count(), work.log());
        work.refine_positions(
            &input_pos,
            &input_tris,
            &owner,
            &refine::Params {
                light_passes: if options.strict_order { 2 } else { 1 },
                centroid_stride: if options.strict_order { 1 } else { 2 },
                ..refine::Params::default()
            },
        );
        owner
    });
    note_early_stop(&outcome, &work, target, options, &mut report);

    let out = work.finish();
    let skin = output_skin(
        model,
        &attrs,
        &out.kept,
        owner.as_deref(),
        &work,
        &input_pos,
        &input_tris,
    );
    Ok((
        to_model(out, &attrs, centre, model.rig.as_ref(), skin),
        report,
    ))
}

/// The attributes that ride along with the collapses: the mesh's normals, colours and texture
/// coordinates and the rig's skin.
fn attributes_of(model: &Model) -> Attributes {
    let mesh = &model.mesh;
    Attributes {
        normals: mesh
            .normals
            .as_ref()
            .map(|n| n.iter().map(|v| [v.x, v.y, v.z]).collect()),
        colors: mesh.colors.clone(),
        uvs: mesh.uvs.clone(),
        skin: model
            .rig
            .as_ref()
            .map(|r| (r.skin.joints.clone(), r.skin.weights.clone())),
    }
}

/// The target in triangles, once the options are known to make sense.
fn check_options(options: &Options, input: usize) -> Result<usize, DecimateError> {
    let target = options.target.triangles(input)?;
    if let Some(e) = options.max_error_mm
        && !(e.is_finite() && e >= 0.0)
    {
        return Err(DecimateError::BadOption {
            option: "max_error_mm",
            value: e,
        });
    }
    let bw = options.boundary_weight;
    if !(bw.is_finite() && bw >= 0.0) {
        return Err(DecimateError::BadOption {
            option: "boundary_weight",
            value: bw,
        });
    }
    Ok(target)
}

/// The triangles with three distinct vertices (the others have no area to keep), within what
/// the loop's u32 face lists and queue entries can index.
fn distinct_triangles(mesh: &Mesh, report: &mut Report) -> Result<Vec<[u32; 3]>, DecimateError> {
    let input = mesh.triangle_count();
    let tris: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .copied()
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[2] != t[0])
        .collect();
    if tris.is_empty() {
        return Err(DecimateError::NoDistinctTriangles { input });
    }
    // Face lists and queue entries index in u32 with room to grow.
    if tris.len() > MAX_TRIANGLES {
        return Err(DecimateError::TooManyTriangles {
            count: tris.len(),
            max: MAX_TRIANGLES,
        });
    }
    if tris.len() < input {
        report.notes.push(format!(
            "dropped {} triangles that repeat a vertex",
            input - tris.len()
        ));
    }
    Ok(tris)
}

/// A rigged model's sample poses: each vertex's quadric gets its posed surfaces' share, and the
/// posed input is returned for the joined phase to cost its merges in. `None` without a rig,
/// without samples, or when the rig cannot be posed (said in a note).
fn add_pose_quadrics<'a>(
    model: &Model,
    options: &Options,
    centre: Point3<f64>,
    input_tris: &'a [[u32; 3]],
    work: &mut Work,
    report: &mut Report,
) -> Result<Option<pose::PoseInput<'a>>, DecimateError> {
    let (Some(rig), true) = (model.rig.as_ref(), options.pose_samples > 0) else {
        return Ok(None);
    };
    let pw = f64::from(options.pose_weight);
    if !(pw.is_finite() && pw >= 0.0) {
        return Err(DecimateError::BadOption {
            option: "pose_weight",
            value: options.pose_weight,
        });
    }
    let poses = pose::sample_poses(options.pose_samples);
    match pose::pose_quadrics(rig, &model.mesh.positions, centre, input_tris, &poses) {
        Ok((extra, posed)) => {
            work.add_quadrics(extra, pw * OWN_POSE_SHARE);
            Ok(Some(pose::PoseInput {
                posed,
                tris: input_tris,
                weight: pw,
            }))
        }
        Err(e) => {
            report.notes.push(format!(
                "quadrics measure the rest pose only: the rig cannot be posed ({e:#})"
            ));
            Ok(None)
        }
    }
}

/// Says why the loop stopped above the target, when it did.
fn note_early_stop(
    outcome: &collapse::Outcome,
    work: &Work,
    target: usize,
    options: &Options,
    report: &mut Report,
) {
    let left = work.live_triangles();
    if outcome.stopped_by_error {
        report.notes.push(format!(
            "stopped at {left} triangles (target {target}): the next collapse would exceed the \
             maximum error of {} mm",
            options.max_error_mm.unwrap_or(0.0)
        ));
    } else if left > target {
        report.notes.push(format!(
            "stopped at {left} triangles (target {target}): no remaining collapse keeps the \
             surface manifold and unfolded"
        ));
    }
}

/// The kept vertices' skin weights. Where the merges were costed in the poses, each vertex
/// keeps the better of the replayed blend and the weights of the surface under it. Without the
/// poses' term there is nothing to choose by, and the surface's weights alone were no better
/// (docs/decimate.md).
fn output_skin(
    model: &Model,
    attrs: &Attributes,
    kept: &[usize],
    owner: Option<&[u32]>,
    work: &Work,
    input_pos: &[[f64; 3]],
    input_tris: &[[u32; 3]],
) -> Option<SkinWeights> {
    let replayed = attrs.skin.as_ref().map(|(joints, weights)| {
        let lists: Vec<Vec<(usize, f32)>> = kept
            .iter()
            .map(|&k| {
                joints[k]
                    .iter()
                    .zip(&weights[k])
                    .map(|(&j, &w)| (usize::from(j), w))
                    .collect()
            })
            .collect();
        SkinWeights::from_lists(&lists, 0)
    });
    match (owner, model.rig.as_ref(), replayed, work.pose_term()) {
        (Some(owner), Some(rig), Some(replayed), Some(pose)) => Some(reweight::choose(
            reweight::surface_weights(
                input_pos,
                input_tris,
                &rig.skin,
                owner,
                work.positions(),
                kept,
            ),
            replayed,
            kept,
            work.positions(),
            pose,
        )),
        (_, _, replayed, _) => replayed,
    }
}

/// The decimated mesh as a model: positions moved back from the centred frame, the kept
/// vertices' attributes, `skin` the weights of the kept vertices.
fn to_model(
    out: Decimated,
    attrs: &Attributes,
    centre: Point3<f64>,
    rig: Option<&Rig>,
    skin: Option<SkinWeights>,
) -> Model {
    let Decimated {
        kept,
        positions,
        triangles,
    } = out;
    let positions = positions
        .iter()
        .map(|p| Point3::new(p[0] + centre.x, p[1] + centre.y, p[2] + centre.z).cast::<f32>())
        .collect();
    let pick = |v: &Vec<[f32; 3]>| kept.iter().map(|&k| v[k]).collect::<Vec<_>>();
    let mesh = Mesh {
        positions,
        normals: attrs.normals.as_ref().map(|nrm| {
            pick(nrm)
                .into_iter()
                .map(|[x, y, z]| Vector3::new(x, y, z))
                .collect()
        }),
        colors: attrs.colors.as_ref().map(pick),
        uvs: attrs
            .uvs
            .as_ref()
            .map(|uv| kept.iter().map(|&k| uv[k]).collect()),
        triangles,
    };
    let rig = rig.map(|r| {
        let skin = skin.unwrap_or_default();
        Rig {
            skeleton: r.skeleton.clone(),
            skin,
            inverse_bind: r.inverse_bind.clone(),
        }
    });
    Model { mesh, rig }
}
