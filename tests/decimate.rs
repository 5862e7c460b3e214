//! Quadric edge collapse (`src/decimate/`): shape kept, topology kept, attributes and skin
//! carried, bad input refused.

mod common;

use avatar::body::{Joint, Model, Rig, Skeleton, SkinWeights};
use avatar::decimate::{DecimateError, Options, Report, Target, simplify};
use avatar::mesh::Mesh;
use nalgebra::{Point3, Translation3, Vector3};
use std::collections::HashMap;
use std::time::Instant;

const RADIUS_MM: f32 = 1000.0;

/// A geodesic sphere: every icosahedron face split into `freq^2` triangles (20 freq^2 in all),
/// vertices pushed out to `RADIUS_MM` (times `1 + noise * (pseudo-random in -1..1)`).
fn geodesic_sphere(freq: u16, noise: f32) -> Mesh {
    let (corners, faces) = common::shapes::icosahedron();
    let faces = faces.map(|f| f.map(|i| i as u16));
    let mut index: HashMap<[(u16, u16); 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut rng = 12345u64;
    let n = freq;
    // A point by its integer barycentric weights on the corners, keyed canonically so that
    // faces sharing an edge share its vertices.
    let mut vertex = |bary: [(u16, u16); 3], positions: &mut Vec<Point3<f32>>| -> u32 {
        let mut key = bary.map(|(c, w)| if w == 0 { (u16::MAX, 0) } else { (c, w) });
        key.sort();
        *index.entry(key).or_insert_with(|| {
            let mut p = [0f64; 3];
            for &(c, w) in key.iter().filter(|k| k.1 > 0) {
                for (k, pk) in p.iter_mut().enumerate() {
                    *pk += corners[c as usize][k] * f64::from(w) / f64::from(n);
                }
            }
            let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = ((rng >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0;
            let r = f64::from(RADIUS_MM) * (1.0 + f64::from(noise) * u);
            positions.push(Point3::new(p[0], p[1], p[2]).map(|c| (c / len * r) as f32));
            (positions.len() - 1) as u32
        })
    };
    let mut triangles = Vec::new();
    for [a, b, c] in faces {
        let mut id = |i: u16, j: u16, positions: &mut Vec<Point3<f32>>| {
            vertex([(a, n - i - j), (b, i), (c, j)], positions)
        };
        for i in 0..n {
            for j in 0..n - i {
                let p00 = id(i, j, &mut positions);
                let p10 = id(i + 1, j, &mut positions);
                let p01 = id(i, j + 1, &mut positions);
                triangles.push([p00, p10, p01]);
                if i + j + 1 < n {
                    let p11 = id(i + 1, j + 1, &mut positions);
                    triangles.push([p10, p11, p01]);
                }
            }
        }
    }
    Mesh {
        positions,
        triangles,
        ..Mesh::default()
    }
}

/// Splits every triangle into four at its edge midpoints (flat: the shape is unchanged).
fn subdivide(mesh: &Mesh) -> Mesh {
    let mut positions = mesh.positions.clone();
    let mut mids: HashMap<(u32, u32), u32> = HashMap::new();
    let mut triangles = Vec::new();
    for &[a, b, c] in &mesh.triangles {
        let mut mid = |x: u32, y: u32| {
            *mids.entry((x.min(y), x.max(y))).or_insert_with(|| {
                let p = nalgebra::center(&positions[x as usize], &positions[y as usize]);
                positions.push(p);
                (positions.len() - 1) as u32
            })
        };
        let (ab, bc, ca) = (mid(a, b), mid(b, c), mid(c, a));
        triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    Mesh {
        positions,
        triangles,
        ..Mesh::default()
    }
}

/// A flat `nx` by `ny` grid of 10 mm squares at z = 0, two triangles each, facing +z.
fn grid(nx: u32, ny: u32) -> Mesh {
    let positions = (0..=ny)
        .flat_map(|y| (0..=nx).map(move |x| Point3::new(x as f32 * 10.0, y as f32 * 10.0, 0.0)))
        .collect();
    let id = |x: u32, y: u32| y * (nx + 1) + x;
    let mut triangles = Vec::new();
    for y in 0..ny {
        for x in 0..nx {
            triangles.push([id(x, y), id(x + 1, y), id(x + 1, y + 1)]);
            triangles.push([id(x, y), id(x + 1, y + 1), id(x, y + 1)]);
        }
    }
    Mesh {
        positions,
        triangles,
        ..Mesh::default()
    }
}

const CYL_RADIUS_MM: f32 = 50.0;
const CYL_LENGTH_MM: f32 = 400.0;

/// An open tube along +y (a leg), radius 50 mm, rings every 10 mm, with normals, uvs and
/// colours; joint 0 at y = 0, joint 1 at y = 200; weights blend from one to the other over
/// y = 150..250.
fn skinned_cylinder(segments: u32) -> Model {
    let rings = (CYL_LENGTH_MM / 10.0) as u32 + 1;
    let mut mesh = Mesh::default();
    let (mut normals, mut uvs, mut colors, mut lists) = (vec![], vec![], vec![], vec![]);
    for r in 0..rings {
        let y = r as f32 * 10.0;
        for s in 0..segments {
            let a = s as f32 / segments as f32 * std::f32::consts::TAU;
            let (x, z) = (a.cos(), a.sin());
            mesh.positions
                .push(Point3::new(CYL_RADIUS_MM * x, y, CYL_RADIUS_MM * z));
            normals.push(Vector3::new(x, 0.0, z));
            uvs.push([s as f32 / segments as f32, y / CYL_LENGTH_MM]);
            colors.push([y / CYL_LENGTH_MM, 0.5, 1.0 - y / CYL_LENGTH_MM]);
            let w1 = ((y - 150.0) / 100.0).clamp(0.0, 1.0);
            lists.push(vec![(0, 1.0 - w1), (1, w1)]);
        }
    }
    for r in 0..rings - 1 {
        for s in 0..segments {
            let a = r * segments + s;
            let b = r * segments + (s + 1) % segments;
            let (c, d) = (a + segments, b + segments);
            // Counter-clockwise seen from outside (normals point away from the axis).
            mesh.triangles.push([a, c, b]);
            mesh.triangles.push([b, c, d]);
        }
    }
    mesh.normals = Some(normals);
    mesh.uvs = Some(uvs);
    mesh.colors = Some(colors);
    let joint = |name: &str, parent, y| Joint {
        name: name.into(),
        parent,
        rest_local: Translation3::new(0.0, y, 0.0).to_homogeneous(),
        limits: None,
    };
    let skeleton = Skeleton::new(vec![joint("hip", None, 0.0), joint("knee", Some(0), 200.0)])
        .expect("valid skeleton");
    let skin = SkinWeights::from_lists(&lists, 0);
    Model {
        mesh,
        rig: Some(Rig::from_rest(skeleton, skin)),
    }
}

fn run(mesh: Mesh, target: Target, max_error_mm: Option<f32>) -> (Model, Report) {
    let options = Options {
        target,
        max_error_mm,
        ..Options::default()
    };
    simplify(&Model::unrigged(mesh), &options).expect("simplify")
}

fn area(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].cast::<f64>());
            (b - a).cross(&(c - a)).norm() / 2.0
        })
        .sum()
}

/// Vertices on edges used by a single triangle.
fn boundary_vertices(mesh: &Mesh) -> Vec<u32> {
    let mut count: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut v: Vec<u32> = count
        .iter()
        .filter(|(_, c)| **c == 1)
        .flat_map(|(&(a, b), _)| [a, b])
        .collect();
    v.sort();
    v.dedup();
    v
}

#[test]
fn sphere_200k_to_2k_stays_a_watertight_sphere() {
    let sphere = geodesic_sphere(100, 0.0);
    assert_eq!(sphere.triangle_count(), 200_000);
    assert!(sphere.topology().is_watertight_manifold());
    let t0 = Instant::now();
    let (out, report) = run(sphere, Target::Triangles(2000), None);
    let seconds = t0.elapsed().as_secs_f64();
    let m = &out.mesh;
    let worst_mm = m
        .positions
        .iter()
        .map(|p| (p.coords.norm() - RADIUS_MM).abs())
        .fold(0.0, f32::max);
    let worst_centroid_mm = m
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| m.positions[i as usize].coords);
            ((a + b + c) / 3.0).norm() - RADIUS_MM
        })
        .fold(0.0, |w: f32, d| w.max(d.abs()));
    let volume = 4.0 / 3.0 * std::f64::consts::PI * f64::from(RADIUS_MM).powi(3);
    let volume_error = (m.signed_volume() - volume).abs() / volume;
    eprintln!(
        "sphere 200k -> {} triangles in {seconds:.3} s: worst vertex {worst_mm:.2} mm, worst \
         face centre {worst_centroid_mm:.2} mm off the sphere, volume off by {:.3} %, {report:?}",
        m.triangle_count(),
        volume_error * 100.0
    );
    assert!(m.topology().is_watertight_manifold(), "{:?}", m.topology());
    assert!(
        (1998..=2000).contains(&m.triangle_count()),
        "{}",
        m.triangle_count()
    );
    assert_eq!(report.output_triangles, m.triangle_count());
    assert_eq!(
        m.vertex_count(),
        m.triangle_count() / 2 + 2,
        "compacted, genus 0"
    );
    // 2000 triangles on this sphere have ~120 mm edges, whose chords sag ~1.8 mm below it: the
    // optimal placement splits that error (vertices a little outside, face centres a little
    // inside, ~2.4 mm for an ideal equilateral tiling). The final fit to the input pushes the
    // vertices of the largest faces out a little further (measured 3.1 mm).
    assert!(worst_mm < 3.5, "{worst_mm} mm");
    assert!(worst_centroid_mm < 4.0, "{worst_centroid_mm} mm");
    assert!(volume_error < 0.01, "{volume_error}");
    assert!(m.signed_volume() > 0.0, "orientation kept");
    assert!(report.max_error_mm < 3.0, "{}", report.max_error_mm);
    // Speed is the benchmark's (`pipeline/bench-decimate`: 0.3 s on two cores), not a test's: a
    // time bound here failed only when other work shared the cores.
    eprintln!("200k -> 2k sphere in {seconds:.2} s");
    assert_eq!(report.input_non_manifold_edges, 0);
    m.validate().unwrap();
}

#[test]
fn subdivided_box_goes_back_to_its_corners() {
    let mut m = Mesh::cuboid(
        Point3::new(5.0, -3.0, 2.0),
        Vector3::new(300.0, 200.0, 100.0),
    );
    for _ in 0..4 {
        m = subdivide(&m);
    }
    assert_eq!(m.triangle_count(), 12 * 256);
    let volume = 300.0 * 200.0 * 100.0;
    let (out, report) = run(m, Target::Triangles(12), Some(0.01));
    let m = &out.mesh;
    eprintln!("box: {report:?}");
    assert!(m.topology().is_watertight_manifold(), "{:?}", m.topology());
    assert!(m.triangle_count() <= 16, "{}", m.triangle_count());
    assert!(
        (m.signed_volume() - volume).abs() < 1e-3 * volume,
        "{}",
        m.signed_volume()
    );
    assert!(report.max_error_mm < 0.01, "{}", report.max_error_mm);
    // Every box corner survives.
    for i in 0..8 {
        let s = |bit: u32| if i & bit != 0 { 1.0 } else { -1.0 };
        let c = Point3::new(5.0 + 150.0 * s(1), -3.0 + 100.0 * s(2), 2.0 + 50.0 * s(4));
        assert!(
            m.positions.iter().any(|p| (p - c).norm() < 1e-3),
            "corner {c} lost"
        );
    }
}

#[test]
fn a_box_cannot_collapse_below_a_closed_solid() {
    let m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
    let (out, report) = run(m, Target::Triangles(0), None);
    let m = &out.mesh;
    assert!(m.topology().is_watertight_manifold(), "{:?}", m.topology());
    assert!(m.triangle_count() >= 4, "{}", m.triangle_count());
    assert!(m.signed_volume() > 0.0);
    assert!(report.rejected_topology > 0, "{report:?}");
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("no remaining collapse")),
        "{:?}",
        report.notes
    );
}

#[test]
fn flat_grid_decimates_to_a_few_triangles_and_keeps_its_outline() {
    let (w, h) = (400.0, 300.0);
    let input = grid(40, 30);
    let (out, report) = run(input, Target::Triangles(2), Some(0.01));
    let m = &out.mesh;
    eprintln!("grid 2400 -> {}: {report:?}", m.triangle_count());
    assert!(m.triangle_count() <= 8, "{} triangles", m.triangle_count());
    assert!(report.max_error_mm < 1e-3, "{}", report.max_error_mm);
    let topo = m.topology();
    assert_eq!(
        topo.non_manifold_edges + topo.misoriented_edges,
        0,
        "{topo:?}"
    );
    assert!(m.positions.iter().all(|p| p.z.abs() < 1e-3));
    assert!((area(m) - w * h).abs() < 1e-3 * w * h, "area {}", area(m));
    for v in boundary_vertices(m) {
        let p = m.positions[v as usize];
        let off =
            p.x.abs()
                .min((p.x - w as f32).abs())
                .min(p.y.abs())
                .min((p.y - h as f32).abs());
        assert!(
            off < 1e-3,
            "boundary vertex {p} is {off} mm off the outline"
        );
    }
    for c in [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]] {
        let c = Point3::new(c[0] as f32, c[1] as f32, 0.0);
        assert!(
            m.positions.iter().any(|p| (p - c).norm() < 1e-3),
            "corner {c} lost"
        );
    }
    // Every triangle still faces +z.
    for t in &m.triangles {
        let [a, b, c] = t.map(|i| m.positions[i as usize]);
        assert!((b - a).cross(&(c - a)).z > 0.0);
    }
}

#[test]
fn skinned_cylinder_keeps_normalised_weights_and_the_rig() {
    let model = skinned_cylinder(32);
    model.validate().unwrap();
    let input_tris = model.mesh.triangle_count();
    let options = Options {
        target: Target::Ratio(0.1),
        ..Options::default()
    };
    let (out, report) = simplify(&model, &options).unwrap();
    eprintln!(
        "cylinder {input_tris} -> {}: {report:?}",
        out.mesh.triangle_count()
    );
    out.validate().unwrap();
    let m = &out.mesh;
    let target = input_tris / 10;
    assert!(m.triangle_count() <= target && m.triangle_count() + 2 >= target);
    let rig = out.rig.as_ref().unwrap();
    let rig_in = model.rig.as_ref().unwrap();
    assert_eq!(rig.skeleton, rig_in.skeleton);
    assert_eq!(rig.inverse_bind, rig_in.inverse_bind);
    assert_eq!(rig.skin.len(), m.vertex_count());
    assert!(
        rig.skin.max_sum_error() < 1e-5,
        "{}",
        rig.skin.max_sum_error()
    );
    let weight_of = |v: usize, joint: u16| -> f32 {
        (0..4)
            .filter(|&k| rig.skin.joints[v][k] == joint)
            .map(|k| rig.skin.weights[v][k])
            .sum()
    };
    // The vertices nearest the middle of each bone stay fully on that bone.
    for (y, joint) in [(100.0, 0), (320.0, 1)] {
        let centre = Point3::new(CYL_RADIUS_MM, y, 0.0);
        let v = (0..m.vertex_count())
            .min_by(|&a, &b| {
                let d = |i: usize| (m.positions[i] - centre).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        assert!(
            weight_of(v, joint) > 0.99,
            "vertex {} weight {}",
            m.positions[v],
            weight_of(v, joint)
        );
    }
    // Rims stay at the ends; the tube stays round.
    for v in boundary_vertices(m) {
        let y = m.positions[v as usize].y;
        assert!(
            y.abs() < 1e-3 || (y - CYL_LENGTH_MM).abs() < 1e-3,
            "rim vertex at y = {y}"
        );
    }
    let normals = m.normals.as_ref().unwrap();
    for (p, n) in m.positions.iter().zip(normals) {
        let r = (p.x * p.x + p.z * p.z).sqrt();
        assert!((r - CYL_RADIUS_MM).abs() < 2.0, "vertex {p} at radius {r}");
        assert!((n.norm() - 1.0).abs() < 1e-4);
        let radial = Vector3::new(p.x, 0.0, p.z) / r;
        assert!(n.dot(&radial) > 0.9, "normal {n} at {p}");
    }
    let uvs = m.uvs.as_ref().unwrap();
    let colors = m.colors.as_ref().unwrap();
    assert_eq!(
        (uvs.len(), colors.len()),
        (m.vertex_count(), m.vertex_count())
    );
    for ((p, uv), c) in m.positions.iter().zip(uvs).zip(colors) {
        // v and the red channel both follow y along the edges they were blended on.
        assert!(
            (uv[1] * CYL_LENGTH_MM - p.y).abs() < 1.0,
            "uv {uv:?} at {p}"
        );
        assert!(
            (c[0] * CYL_LENGTH_MM - p.y).abs() < 1.0,
            "colour {c:?} at {p}"
        );
    }
}

#[test]
fn same_input_gives_the_same_output() {
    let sphere = geodesic_sphere(20, 0.002);
    let model = skinned_cylinder(24);
    for input in [Model::unrigged(sphere), model] {
        let options = Options {
            target: Target::Ratio(0.05),
            ..Options::default()
        };
        let a = simplify(&input, &options).unwrap();
        let b = simplify(&input, &options).unwrap();
        assert_eq!(a, b);
        assert!(a.1.collapses > 0);
    }
}

#[test]
fn noisy_sphere_stays_watertight() {
    let sphere = geodesic_sphere(30, 0.01);
    let (out, report) = run(sphere, Target::Triangles(300), None);
    eprintln!("noisy sphere: {report:?}");
    assert!(out.mesh.topology().is_watertight_manifold());
    assert!(out.mesh.triangle_count() <= 300 && out.mesh.triangle_count() >= 298);
}

#[test]
fn max_error_stops_early_and_says_so() {
    // 8000 triangles go cheapest first; 32000 in halves, in passes first.
    for freq in [20, 40] {
        let sphere = geodesic_sphere(freq, 0.0);
        let (out, report) = run(sphere, Target::Triangles(20), Some(1.0));
        assert!(out.mesh.triangle_count() > 20);
        assert!(report.max_error_mm <= 1.0, "{}", report.max_error_mm);
        assert!(
            report.notes.iter().any(|n| n.contains("maximum error")),
            "{:?}",
            report.notes
        );
        assert!(out.mesh.topology().is_watertight_manifold());
    }
}

#[test]
fn empty_mesh_is_an_error() {
    let e = simplify(&Model::default(), &Options::default()).unwrap_err();
    assert!(matches!(e, DecimateError::EmptyMesh), "{e}");
}

#[test]
fn invalid_models_and_options_are_errors() {
    let mut m = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
    m.positions[2].y = f32::NAN;
    let e = simplify(&Model::unrigged(m), &Options::default()).unwrap_err();
    // The model's own check says what is wrong; the error says it is the model.
    let e = anyhow::Error::from(e);
    assert!(e.is::<DecimateError>());
    assert!(format!("{e:#}").contains("non-finite"), "{e:#}");

    let mut m = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
    m.triangles[5][0] = 99;
    let e = simplify(&Model::unrigged(m), &Options::default()).unwrap_err();
    let DecimateError::InvalidModel(cause) = e else {
        panic!("{e}");
    };
    assert!(
        format!("{cause:#}").contains("triangle 5 uses vertex 99"),
        "{cause:#}"
    );

    let m = Model::unrigged(Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0)));
    let bad = |options: Options, what: &str| {
        let e = simplify(&m, &options).unwrap_err();
        assert!(
            matches!(e, DecimateError::BadOption { option, .. } if option == what),
            "{e}"
        );
    };
    bad(
        Options {
            target: Target::Ratio(f32::NAN),
            ..Options::default()
        },
        "target ratio",
    );
    bad(
        Options {
            max_error_mm: Some(-1.0),
            ..Options::default()
        },
        "max_error_mm",
    );
    bad(
        Options {
            boundary_weight: f32::INFINITY,
            ..Options::default()
        },
        "boundary_weight",
    );
}

#[test]
fn target_not_below_input_returns_it_unchanged() {
    let model = skinned_cylinder(8);
    let n = model.mesh.triangle_count();
    for target in [
        Target::Triangles(n),
        Target::Triangles(n + 100),
        Target::Ratio(1.0),
    ] {
        let options = Options {
            target,
            ..Options::default()
        };
        let (out, report) = simplify(&model, &options).unwrap();
        assert_eq!(out, model);
        assert_eq!((report.input_triangles, report.output_triangles), (n, n));
        assert_eq!(report.collapses, 0);
        assert!(
            report.notes.iter().any(|n| n.contains("unchanged")),
            "{:?}",
            report.notes
        );
    }
}

#[test]
fn non_manifold_input_is_decimated_with_a_note() {
    let mut m = grid(20, 20);
    // A fin on the interior edge (10,10)-(11,11): that edge now has three triangles.
    let (a, b) = (10 * 21 + 10, 11 * 21 + 11);
    m.positions.push(Point3::new(105.0, 105.0, 50.0));
    m.triangles.push([a, b, m.positions.len() as u32 - 1]);
    assert_eq!(m.topology().non_manifold_edges, 1);
    let (out, report) = run(m, Target::Triangles(50), None);
    assert_eq!(report.input_non_manifold_edges, 1);
    assert!(
        report.notes.iter().any(|n| n.contains("not manifold")),
        "{:?}",
        report.notes
    );
    assert!(
        out.mesh.triangle_count() <= 60,
        "{}",
        out.mesh.triangle_count()
    );
    // The fin's vertices were not moved.
    let fin = Point3::new(105.0, 105.0, 50.0);
    assert!(out.mesh.positions.iter().any(|p| (p - fin).norm() < 1e-4));
    assert_eq!(out.mesh.topology().non_manifold_edges, 1);
}

#[test]
fn tiny_meshes_decimate_without_falling_apart() {
    let tri = Mesh {
        positions: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(0.0, 10.0, 0.0),
        ],
        triangles: vec![[0, 1, 2]],
        ..Mesh::default()
    };
    let (out, report) = run(tri.clone(), Target::Triangles(0), None);
    assert_eq!(out.mesh, tri, "a lone triangle cannot lose an edge");
    assert_eq!(report.collapses, 0);

    let mut quad = tri;
    quad.positions.push(Point3::new(10.0, 10.0, 0.0));
    quad.triangles.push([1, 3, 2]);
    let (out, report) = run(quad, Target::Triangles(0), None);
    assert_eq!(out.mesh.triangle_count(), 1, "{report:?}");
    assert_eq!(out.mesh.vertex_count(), 3);
    out.mesh.validate().unwrap();
}

#[test]
fn triangles_repeating_a_vertex_are_dropped_with_a_note() {
    let mut m = grid(4, 4);
    m.triangles.push([0, 0, 1]);
    let (out, report) = run(m, Target::Triangles(10), None);
    assert!(
        report.notes.iter().any(|n| n.contains("repeat a vertex")),
        "{:?}",
        report.notes
    );
    assert!(
        out.mesh
            .triangles
            .iter()
            .all(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
    );

    let only_degenerate = Mesh {
        positions: vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)],
        triangles: vec![[0, 1, 1], [0, 0, 0]],
        ..Mesh::default()
    };
    let e = simplify(
        &Model::unrigged(only_degenerate),
        &Options {
            target: Target::Triangles(1),
            ..Options::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(e, DecimateError::NoDistinctTriangles { input: 2 }),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// Benchmark inputs (pipeline/bench-decimate runs these ignored tests).

/// Where the benchmark wants its files, or `None` (then the benchmark tests skip).
fn bench_dir() -> Option<std::path::PathBuf> {
    std::env::var_os("AVATAR_BENCH_OUT")
        .filter(|d| !d.is_empty())
        .map(std::path::PathBuf::from)
}

/// Writes the benchmark's inputs into `$AVATAR_BENCH_OUT`: the built-in body M1 as extracted on a
/// 9.3 mm grid (about 200k triangles, not decimated: marching tetrahedra's slivers included;
/// `$AVATAR_BENCH_GRID_MM` changes the step), as `body200k.tri` (rigged) and `body200k.ply`, and
/// when the MakeHuman assets are installed, the female MakeHuman body after one Loop subdivision
/// (`mh107k.*`).
#[test]
#[ignore = "benchmark input writer: AVATAR_BENCH_OUT=dir, run by pipeline/bench-decimate"]
fn write_bench_inputs() {
    use avatar::body::builtin::{BodyField, Preset, Style};
    use avatar::models::{BuildBody, BuildOptions};
    let Some(dir) = bench_dir() else {
        eprintln!("AVATAR_BENCH_OUT is not set: nothing written");
        return;
    };
    std::fs::create_dir_all(&dir).unwrap();
    let t0 = Instant::now();
    let body = BodyField::new(&Preset::M1.shape(), Style::Smooth)
        .unwrap()
        .build(&BuildOptions {
            grid_mm: std::env::var("AVATAR_BENCH_GRID_MM")
                .ok()
                .and_then(|g| g.parse().ok())
                .unwrap_or(9.3),
            triangles: None,
        })
        .unwrap();
    eprintln!(
        "body: {} triangles in {:.1} s, {:?}",
        body.mesh.triangle_count(),
        t0.elapsed().as_secs_f64(),
        body.mesh.topology()
    );
    let mut inputs = vec![("body200k", body)];
    if avatar::body::makehuman::cache_dir().is_some() {
        let mh = avatar::body::makehuman::by_spec("female").unwrap();
        inputs.push(("mh107k", loop_subdivide(&mh)));
    } else {
        eprintln!("no MakeHuman cache (pipeline/fetch-makehuman): MakeHuman input skipped");
    }
    for (name, model) in &inputs {
        model.validate().unwrap();
        avatar::io::model::save(&dir.join(format!("{name}.tri")), model).unwrap();
        avatar::io::model::save(&dir.join(format!("{name}.ply")), model).unwrap();
        eprintln!("wrote {name}: {} triangles", model.mesh.triangle_count());
    }
}

/// One step of Loop subdivision (smooth: a finer version of the same limit surface), with
/// colours, uvs and skin weights averaged onto the new edge vertices and normals recomputed.
fn loop_subdivide(model: &Model) -> Model {
    let mesh = &model.mesh;
    let n = mesh.vertex_count();
    // Undirected edge -> (opposite vertices, new vertex index).
    let mut edges: HashMap<(u32, u32), (Vec<u32>, u32)> = HashMap::new();
    let mut order = Vec::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
            let key = (a.min(b), a.max(b));
            let next = (n + order.len()) as u32;
            let e = edges.entry(key).or_insert_with(|| {
                order.push(key);
                (Vec::new(), next)
            });
            e.0.push(c);
        }
    }
    let p = |i: u32| mesh.positions[i as usize].coords.cast::<f64>();
    let mut ring: Vec<Vec<u32>> = vec![Vec::new(); n];
    let mut rim: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (&(a, b), (opp, _)) in &edges {
        ring[a as usize].push(b);
        ring[b as usize].push(a);
        if opp.len() != 2 {
            rim[a as usize].push(b);
            rim[b as usize].push(a);
        }
    }
    let mut positions: Vec<Point3<f32>> = (0..n)
        .map(|v| {
            let here = p(v as u32);
            let out = if !rim[v].is_empty() {
                if rim[v].len() == 2 {
                    here * 0.75 + (p(rim[v][0]) + p(rim[v][1])) * 0.125
                } else {
                    here
                }
            } else if ring[v].is_empty() {
                here
            } else {
                let k = ring[v].len() as f64;
                let c = 0.375 + 0.25 * (std::f64::consts::TAU / k).cos();
                let beta = (0.625 - c * c) / k;
                let sum = ring[v].iter().fold(Vector3::zeros(), |s, &w| s + p(w));
                here * (1.0 - k * beta) + sum * beta
            };
            Point3::from(out.cast::<f32>())
        })
        .collect();
    for key in &order {
        let (opp, _) = &edges[key];
        let (a, b) = (p(key.0), p(key.1));
        let q = if opp.len() == 2 {
            (a + b) * 0.375 + (p(opp[0]) + p(opp[1])) * 0.125
        } else {
            (a + b) * 0.5
        };
        positions.push(Point3::from(q.cast::<f32>()));
    }
    let mid = |key: &(u32, u32)| edges[key].1;
    let mut triangles = Vec::with_capacity(mesh.triangle_count() * 4);
    for &[a, b, c] in &mesh.triangles {
        let e = |x: u32, y: u32| mid(&(x.min(y), x.max(y)));
        let (ab, bc, ca) = (e(a, b), e(b, c), e(c, a));
        triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    let average = |v: &Vec<[f32; 3]>| {
        let mut out = v.clone();
        out.extend(order.iter().map(|&(a, b)| {
            let (x, y) = (v[a as usize], v[b as usize]);
            [0, 1, 2].map(|k| (x[k] + y[k]) / 2.0)
        }));
        out
    };
    let mut out = Mesh {
        positions,
        colors: mesh.colors.as_ref().map(average),
        uvs: mesh.uvs.as_ref().map(|uv| {
            let mut out = uv.clone();
            out.extend(order.iter().map(|&(a, b)| {
                let (x, y) = (uv[a as usize], uv[b as usize]);
                [(x[0] + y[0]) / 2.0, (x[1] + y[1]) / 2.0]
            }));
            out
        }),
        triangles,
        normals: None,
    };
    if mesh.normals.is_some() {
        out.compute_normals();
    }
    let rig = model.rig.as_ref().map(|r| {
        let list = |v: usize| -> Vec<(usize, f32)> {
            (0..4)
                .map(|k| (usize::from(r.skin.joints[v][k]), r.skin.weights[v][k]))
                .filter(|&(_, w)| w > 0.0)
                .collect()
        };
        let mut lists: Vec<Vec<(usize, f32)>> = (0..n).map(list).collect();
        lists.extend(order.iter().map(|&(a, b)| {
            let mut l: Vec<(usize, f32)> = Vec::new();
            for (j, w) in list(a as usize).into_iter().chain(list(b as usize)) {
                match l.iter_mut().find(|(k, _)| *k == j) {
                    Some(e) => e.1 += w / 2.0,
                    None => l.push((j, w / 2.0)),
                }
            }
            l
        }));
        Rig {
            skeleton: r.skeleton.clone(),
            skin: SkinWeights::from_lists(&lists, 0),
            inverse_bind: r.inverse_bind.clone(),
        }
    });
    Model { mesh: out, rig }
}

/// One direction of a Hausdorff distance: mean over area-uniform samples of `from`, max over
/// those and `from`'s vertices, of the exact distance to `to`'s surface (mm).
fn one_way(from: &Mesh, to: &Mesh, spacing_mm: f32) -> (f64, f64) {
    use avatar::mesh::{closest::TriangleIndex, distance::sample_surface};
    let index = TriangleIndex::of_mesh(to);
    let samples = sample_surface(from, spacing_mm);
    let d = index.distances(&samples);
    let mean = d.iter().map(|&x| f64::from(x)).sum::<f64>() / d.len().max(1) as f64;
    let max = d
        .iter()
        .chain(&index.distances(&from.positions))
        .fold(0.0f64, |m, &x| m.max(f64::from(x)));
    (mean, max)
}

/// Symmetric Hausdorff distance between two surfaces, sampled both ways.
#[derive(Debug, Clone, Copy)]
struct Hausdorff {
    /// Mean of the two one-way means, mm.
    mean_mm: f64,
    /// Largest distance either way, mm.
    max_mm: f64,
    /// From `a` to `b` and from `b` to `a`: (mean, max).
    ab: (f64, f64),
    ba: (f64, f64),
}

fn hausdorff(a: &Mesh, b: &Mesh, spacing_mm: f32) -> Hausdorff {
    let (ab, ba) = rayon::join(|| one_way(a, b, spacing_mm), || one_way(b, a, spacing_mm));
    Hausdorff {
        mean_mm: (ab.0 + ba.0) / 2.0,
        max_mm: ab.1.max(ba.1),
        ab,
        ba,
    }
}

/// Sample spacing that puts about `n` samples on `mesh`.
fn spacing_for(mesh: &Mesh, n: f64) -> f32 {
    (area(mesh) / n).sqrt() as f32
}

/// Measures the pairs listed in `$AVATAR_BENCH_OUT/measure.txt` (lines `reference candidate`)
/// into `measure.json`: the benchmark's one error measurement, the same for every simplifier.
#[test]
#[ignore = "benchmark measurement: AVATAR_BENCH_OUT=dir, run by pipeline/bench-decimate"]
fn bench_measure() {
    let Some(dir) = bench_dir() else {
        eprintln!("AVATAR_BENCH_OUT is not set: nothing measured");
        return;
    };
    let list = std::fs::read_to_string(dir.join("measure.txt")).unwrap();
    let mut results = Vec::new();
    let mut meshes: HashMap<String, Mesh> = HashMap::new();
    let mut load = |p: &str| -> Mesh {
        meshes
            .entry(p.to_string())
            .or_insert_with(|| {
                avatar::io::model::load(std::path::Path::new(p))
                    .unwrap()
                    .mesh
            })
            .clone()
    };
    for line in list.lines().filter(|l| !l.trim().is_empty()) {
        let (r, c) = line.trim().split_once(' ').unwrap();
        let (reference, candidate) = (load(r), load(c));
        let samples: f64 = std::env::var("AVATAR_BENCH_SAMPLES")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(5.0e5);
        let spacing = spacing_for(&reference, samples);
        let h = hausdorff(&reference, &candidate, spacing);
        eprintln!("{c}: mean {:.3} max {:.3} mm", h.mean_mm, h.max_mm);
        results.push(serde_json::json!({
            "reference": r, "candidate": c,
            "triangles": candidate.triangle_count(),
            "mean_mm": h.mean_mm, "max_mm": h.max_mm,
            "in_to_out": [h.ab.0, h.ab.1], "out_to_in": [h.ba.0, h.ba.1],
            "spacing_mm": spacing,
            "watertight_manifold": candidate.topology().is_watertight_manifold(),
        }));
    }
    let text = serde_json::to_string_pretty(&results).unwrap();
    std::fs::write(dir.join("measure.json"), text).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Skinning survives decimation.

/// `n` poses with every angle uniform within its Table 5.1 limits, from a seeded generator.
fn seeded_poses(n: usize, seed: u64) -> Vec<avatar::body::human::Pose> {
    use avatar::body::human::Pose;
    use avatar::body::pose::ANGLE_LIMITS;
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut p = Pose::rest(Vector3::zeros(), nalgebra::UnitQuaternion::identity());
            for (a, &(lo, hi)) in p.angles.iter_mut().zip(&ANGLE_LIMITS) {
                *a = rng.random_range(lo..=hi);
            }
            p
        })
        .collect()
}

/// The model's mesh skinned into `pose` (dual quaternions, as the tracker renders it).
fn posed(model: &Model, pose: &avatar::body::human::Pose) -> Mesh {
    use avatar::body::human::PoseMap;
    use avatar::body::skinning::{Blend, Skinner};
    let rig = model.rig.as_ref().expect("a rigged model");
    let map = PoseMap::new(&rig.skeleton).unwrap();
    let mut globals = Vec::new();
    map.globals_into(&rig.skeleton, pose, &mut globals);
    let mut positions = Vec::new();
    Skinner::new().skin(
        rig,
        &model.mesh.positions,
        &globals,
        Blend::DualQuaternion,
        &mut positions,
    );
    Mesh {
        positions,
        triangles: model.mesh.triangles.clone(),
        ..Mesh::default()
    }
}

/// `mesh` with `full`'s rig, each vertex's weights read off `full`'s surface at its closest
/// point (barycentric over the closest triangle; `SkinWeights::from_lists` merges them by
/// joint and keeps the four strongest).
fn rigged_by_closest_point(full: &Model, mesh: Mesh) -> Model {
    use avatar::mesh::closest::TriangleIndex;
    use rayon::prelude::*;
    let rig = full.rig.as_ref().expect("a rigged model");
    let index = TriangleIndex::new(&full.mesh.positions, &full.mesh.triangles);
    let lists: Vec<Vec<(usize, f32)>> = mesh
        .positions
        .par_iter()
        .map(|p| {
            let hit = index.closest(p).unwrap();
            let corners = index.triangle(hit.triangle);
            corners
                .iter()
                .zip(hit.bary)
                .flat_map(|(&v, b)| {
                    rig.skin
                        .influences(v as usize)
                        .map(move |(j, w)| (j, w * b))
                })
                .collect()
        })
        .collect();
    Model {
        mesh,
        rig: Some(Rig {
            skeleton: rig.skeleton.clone(),
            skin: SkinWeights::from_lists(&lists, 0),
            inverse_bind: rig.inverse_bind.clone(),
        }),
    }
}

/// How a decimated model skins against the full one: symmetric Hausdorff distances at rest and
/// per pose, how far the decimated vertices land from the posed full surface, and, for scale,
/// the distance of the posed full surface to its own decimation to the same face count (the
/// best a single mesh could do in that pose).
struct SkinningFigures {
    rest: Hausdorff,
    posed: Vec<Hausdorff>,
    /// Per pose: the largest distance of a posed decimated vertex to the posed full surface.
    vertex_max_mm: Vec<f64>,
    /// Per pose: the mean figure of the posed full mesh decimated directly.
    direct_mean_mm: Vec<f64>,
}

impl SkinningFigures {
    fn mean_of(v: impl Iterator<Item = f64>) -> f64 {
        let v: Vec<f64> = v.collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    fn posed_mean_mm(&self) -> f64 {
        Self::mean_of(self.posed.iter().map(|h| h.mean_mm))
    }

    /// Mean over the poses of the one-way mean from the posed full surface to the posed
    /// decimated one (`ab`) and back (`ba`).
    fn posed_one_way_mm(&self) -> (f64, f64) {
        (
            Self::mean_of(self.posed.iter().map(|h| h.ab.0)),
            Self::mean_of(self.posed.iter().map(|h| h.ba.0)),
        )
    }

    fn worst_posed_mean_mm(&self) -> f64 {
        self.posed.iter().map(|h| h.mean_mm).fold(0.0, f64::max)
    }

    fn worst_posed_max_mm(&self) -> f64 {
        self.posed.iter().map(|h| h.max_mm).fold(0.0, f64::max)
    }

    fn worst_vertex_mm(&self) -> f64 {
        self.vertex_max_mm.iter().copied().fold(0.0, f64::max)
    }

    fn direct_mean_mm(&self) -> f64 {
        Self::mean_of(self.direct_mean_mm.iter().copied())
    }
}

fn skinning_figures(
    full: &Model,
    small: &Model,
    poses: &[avatar::body::human::Pose],
    samples: f64,
    direct: bool,
) -> SkinningFigures {
    use avatar::mesh::closest::TriangleIndex;
    let spacing = spacing_for(&full.mesh, samples);
    let rest = hausdorff(&full.mesh, &small.mesh, spacing);
    let target = Options {
        target: Target::Triangles(small.mesh.triangle_count()),
        ..Options::default()
    };
    let mut figures = SkinningFigures {
        rest,
        posed: Vec::new(),
        vertex_max_mm: Vec::new(),
        direct_mean_mm: Vec::new(),
    };
    for pose in poses {
        let (big, little) = (posed(full, pose), posed(small, pose));
        figures.posed.push(hausdorff(&big, &little, spacing));
        let off = TriangleIndex::of_mesh(&big).distances(&little.positions);
        figures
            .vertex_max_mm
            .push(off.iter().fold(0.0f64, |m, &d| m.max(f64::from(d))));
        if direct {
            let direct = simplify(&Model::unrigged(big.clone()), &target).unwrap().0;
            figures
                .direct_mean_mm
                .push(hausdorff(&big, &direct.mesh, spacing).mean_mm);
        }
    }
    figures
}

#[test]
fn skinning_survives_decimation_of_the_builtin_body() {
    let full = avatar::models::by_name("M1").unwrap();
    assert_eq!(full.mesh.triangle_count(), 16_000);
    let options = Options {
        target: Target::Triangles(1200),
        ..Options::default()
    };
    let (small, report) = simplify(&full, &options).unwrap();
    assert_eq!(report.output_triangles, 1200);
    small.validate().unwrap();
    let rig = small.rig.as_ref().unwrap();
    assert!(
        rig.skin.max_sum_error() < 1e-5,
        "{}",
        rig.skin.max_sum_error()
    );
    let f = skinning_figures(&full, &small, &seeded_poses(20, 7), 5.0e3, true);
    eprintln!(
        "M1 16k -> 1.2k: rest mean {:.3} max {:.2} mm; 20 poses: mean {:.3} (worst {:.3}), worst \
         max {:.2}, decimated vertices at most {:.2} mm off; the posed meshes decimated directly: \
         mean {:.3} mm",
        f.rest.mean_mm,
        f.rest.max_mm,
        f.posed_mean_mm(),
        f.worst_posed_mean_mm(),
        f.worst_posed_max_mm(),
        f.worst_vertex_mm(),
        f.direct_mean_mm()
    );
    // No vertex leaves the posed surface: a dropped or misassigned weight would put it tens of
    // centimetres away in some pose.
    assert!(
        f.worst_vertex_mm() < 2.0 * f.rest.max_mm,
        "a posed vertex is {} mm off (rest max {} mm)",
        f.worst_vertex_mm(),
        f.rest.max_mm
    );
    // No limb tears away: the posed surfaces stay within a small multiple of the rest figure
    // (1.28 times with the merges costed in the poses and each vertex's weights the better of
    // the blend and the surface's, 1.30 with the blend, 1.72 with the per-vertex pose quadrics
    // alone). Not within it: 1200 flat triangles cannot bend at a shoulder turned by 4
    // radians the way 16000 do; docs/decimate.md has the figures.
    assert!(
        f.posed_mean_mm() < 1.6 * f.rest.mean_mm && f.worst_posed_mean_mm() < 2.0 * f.rest.mean_mm,
        "posed mean {} mm (worst {}) against {} mm at rest",
        f.posed_mean_mm(),
        f.worst_posed_mean_mm(),
        f.rest.mean_mm
    );
    // And near what a mesh made for each pose alone gets (1.45 times; 1.48 with the blended
    // weights, 1.72 before the merges were costed in the poses).
    assert!(
        f.posed_mean_mm() < 1.8 * f.direct_mean_mm(),
        "skinned {} mm against {} mm decimating each pose",
        f.posed_mean_mm(),
        f.direct_mean_mm()
    );
}

#[test]
fn pose_quadrics_keep_the_bends_of_a_rigged_body() {
    // The same decimation with quadrics of the rest pose only and with the sample poses' too,
    // both posed in poses the decimation did not see (another seed).
    let full = avatar::models::by_name("M1").unwrap();
    let decimate = |pose_samples| {
        let options = Options {
            target: Target::Triangles(1200),
            pose_samples,
            ..Options::default()
        };
        simplify(&full, &options).unwrap().0
    };
    let poses = seeded_poses(10, 11);
    let rest_only = skinning_figures(&full, &decimate(0), &poses, 5.0e3, false);
    let posed = skinning_figures(
        &full,
        &decimate(Options::default().pose_samples),
        &poses,
        5.0e3,
        false,
    );
    eprintln!(
        "M1 16k -> 1.2k, 10 poses: posed mean {:.3} mm (rest {:.3}) with the rest pose's \
         quadrics only, {:.3} mm (rest {:.3}) with the sample poses'",
        rest_only.posed_mean_mm(),
        rest_only.rest.mean_mm,
        posed.posed_mean_mm(),
        posed.rest.mean_mm
    );
    assert!(
        posed.posed_mean_mm() < 0.9 * rest_only.posed_mean_mm(),
        "posed mean {} mm with the pose quadrics against {} mm without",
        posed.posed_mean_mm(),
        rest_only.posed_mean_mm()
    );
}

#[test]
fn builtin_bodies_stay_watertight_with_weights_summing_to_one() {
    for name in ["F2", "P"] {
        let full = avatar::models::by_name(name).unwrap();
        assert!(full.mesh.topology().is_watertight_manifold());
        for n in [4000, 1200, 300] {
            let options = Options {
                target: Target::Triangles(n),
                ..Options::default()
            };
            let (out, report) = simplify(&full, &options).unwrap();
            out.validate().unwrap();
            let m = &out.mesh;
            assert!(
                m.topology().is_watertight_manifold(),
                "{name} at {n}: {:?}",
                m.topology()
            );
            assert!(m.signed_volume() > 0.0, "{name} at {n}: turned inside out");
            assert!(
                (n - 1..=n).contains(&m.triangle_count()),
                "{name}: {} triangles for {n}",
                m.triangle_count()
            );
            let skin = &out.rig.as_ref().unwrap().skin;
            for (v, w) in skin.weights.iter().enumerate() {
                let sum: f32 = w.iter().sum();
                assert!(
                    (sum - 1.0).abs() < 1e-5,
                    "{name} at {n}: vertex {v} sums to {sum}"
                );
            }
            assert!(report.notes.is_empty(), "{name} at {n}: {:?}", report.notes);
        }
    }
}

#[test]
fn halves_on_two_threads_give_the_same_result_as_on_one() {
    // Large enough to be decimated in halves.
    let sphere = Model::unrigged(geodesic_sphere(40, 0.003));
    assert!(sphere.mesh.triangle_count() >= 30_000);
    let options = Options {
        target: Target::Triangles(1000),
        ..Options::default()
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| simplify(&sphere, &options).unwrap());
    let four = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap()
        .install(|| simplify(&sphere, &options).unwrap());
    assert_eq!(one, four);
    let m = &one.0.mesh;
    assert!(m.topology().is_watertight_manifold());
    assert!((999..=1000).contains(&m.triangle_count()));
    let worst = m
        .positions
        .iter()
        .map(|p| (p.coords.norm() - RADIUS_MM).abs())
        .fold(0.0, f32::max);
    assert!(worst < 20.0, "{worst} mm off the sphere");
}

/// Poses the benchmark's inputs and our decimations of them (`$AVATAR_BENCH_OUT/skinning.txt`,
/// lines `full.tri decimated.tri`) with the 20 seeded poses; writes `skinning.json`.
#[test]
#[ignore = "benchmark skinning figures: AVATAR_BENCH_OUT=dir, run by pipeline/bench-decimate"]
fn bench_skinning() {
    let Some(dir) = bench_dir() else {
        eprintln!("AVATAR_BENCH_OUT is not set: nothing measured");
        return;
    };
    let list = std::fs::read_to_string(dir.join("skinning.txt")).unwrap();
    let poses = seeded_poses(20, 7);
    let mut results = Vec::new();
    let mut cache: HashMap<String, Model> = HashMap::new();
    for line in list.lines().filter(|l| !l.trim().is_empty()) {
        let fields: Vec<&str> = line.split_whitespace().collect();
        let (f, d, peer) = (fields[0], fields[1], fields.get(2));
        let full = cache
            .entry(f.to_string())
            .or_insert_with(|| avatar::io::model::load(std::path::Path::new(f)).unwrap())
            .clone();
        let small = avatar::io::model::load(std::path::Path::new(d)).unwrap();
        let fig = skinning_figures(&full, &small, &poses, 5.0e4, true);
        // The peer's decimation of the same input at the same count, its weights read off the
        // full model's surface: what a simplifier that drops the weights gets back.
        let peer_fig = peer.map(|p| {
            let mesh = avatar::io::model::load(std::path::Path::new(p))
                .unwrap()
                .mesh;
            let peer = rigged_by_closest_point(&full, mesh);
            let fig = skinning_figures(&full, &peer, &poses, 5.0e4, false);
            eprintln!(
                "{p}, weights by closest point: rest {:.3} mm, posed {:.3} mm (worst {:.3})",
                fig.rest.mean_mm,
                fig.posed_mean_mm(),
                fig.worst_posed_mean_mm()
            );
            fig
        });
        let (full_to_small, small_to_full) = fig.posed_one_way_mm();
        eprintln!(
            "{d}: rest {:.3} mm (full -> decimated {:.3}, back {:.3}), posed {:.3} mm (worst \
             {:.3}; full -> decimated {:.3}, back {:.3}), direct {:.3} mm",
            fig.rest.mean_mm,
            fig.rest.ab.0,
            fig.rest.ba.0,
            fig.posed_mean_mm(),
            fig.worst_posed_mean_mm(),
            full_to_small,
            small_to_full,
            fig.direct_mean_mm()
        );
        results.push(serde_json::json!({
            "full": f, "decimated": d,
            "triangles": small.mesh.triangle_count(),
            "rest_mean_mm": fig.rest.mean_mm, "rest_max_mm": fig.rest.max_mm,
            "rest_full_to_decimated_mm": fig.rest.ab.0,
            "rest_decimated_to_full_mm": fig.rest.ba.0,
            "posed_full_to_decimated_mm": full_to_small,
            "posed_decimated_to_full_mm": small_to_full,
            "posed_mean_mm": fig.posed_mean_mm(),
            "worst_posed_mean_mm": fig.worst_posed_mean_mm(),
            "worst_posed_max_mm": fig.worst_posed_max_mm(),
            "worst_vertex_mm": fig.worst_vertex_mm(),
            "direct_mean_mm": fig.direct_mean_mm(),
            "weights_max_sum_error": small.rig.as_ref().map(|r| r.skin.max_sum_error()),
            "peer": peer,
            "peer_rest_mean_mm": peer_fig.as_ref().map(|f| f.rest.mean_mm),
            "peer_posed_mean_mm": peer_fig.as_ref().map(|f| f.posed_mean_mm()),
            "peer_worst_posed_mean_mm": peer_fig.as_ref().map(|f| f.worst_posed_mean_mm()),
        }));
    }
    let text = serde_json::to_string_pretty(&results).unwrap();
    std::fs::write(dir.join("skinning.json"), text).unwrap();
}
