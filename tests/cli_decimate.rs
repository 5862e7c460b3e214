//! `avatar decimate`: the file it writes follows the TRI layout byte for byte, keeps a closed
//! surface closed and the skin weights normalised, and bad input gives one clear error line.

use avatar::body::Model;
use avatar::io;
use avatar::mesh::Mesh;
use nalgebra::{Point3, Vector3};
use std::path::Path;

mod common;
use common::{avatar, fails, ok};

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}

fn f32_at(b: &[u8], off: usize) -> f32 {
    f32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Walks a TRI v10 file by `tri-format.md`, checking every fixed field and padding byte, and
/// returns (vertices, triangles, bones, per-vertex weight sums from the bone lists).
fn walk_tri(b: &[u8]) -> (usize, usize, usize, Vec<f32>) {
    assert_eq!(&b[0..5], b"TRI3D");
    assert_eq!(&b[5..8], &[0, 0, 0], "magic padding");
    assert_eq!(u32_at(b, 8), 10, "triType");
    let name_size = u32_at(b, 12) as usize;
    assert_eq!(u32_at(b, 16), 4, "floatSize");
    assert_eq!(u32_at(b, 20), 0, "drawType");
    let (nv, nn, nt, nc, ni) = (
        u32_at(b, 24) as usize,
        u32_at(b, 28) as usize,
        u32_at(b, 32) as usize,
        u32_at(b, 36) as usize,
        u32_at(b, 40) as usize,
    );
    assert_eq!(nv % 3, 0, "numberOfVertices counts floats");
    let vertices = nv / 3;
    assert_eq!(nn, nv, "3 normal floats per vertex");
    assert!(nt == 0 || nt == 2 * vertices, "texture coordinates");
    assert!(nc == 0 || nc == nv, "colours");
    assert_eq!(ni % 3, 0);
    let bones = u32_at(b, 44) as usize;
    assert!((u32_at(b, 48) as usize) < bones.max(1), "rootBone");
    for (k, want) in [
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ]
    .iter()
    .enumerate()
    {
        assert_eq!(f32_at(b, 52 + 4 * k), *want, "boneGlobalInverseTransform");
    }
    for off in [116, 120, 124, 128, 132] {
        assert_eq!(u32_at(b, off), 0, "texture field at {off}");
    }
    let mut at = 136 + name_size;
    let name = std::str::from_utf8(&b[136..at]).unwrap();
    assert!(name.ends_with(".tri"), "name {name:?}");
    at += 4 * (nv + nn + nt + nc);
    let indices_at = at;
    at += 4 * ni;
    for k in 0..ni {
        assert!((u32_at(b, indices_at + 4 * k) as usize) < vertices);
    }
    let mut sums = vec![0f32; vertices];
    for bone in 0..bones {
        let h = at;
        assert!((u32_at(b, h) as usize) < bones, "bone {bone} parent");
        let weights = u32_at(b, h + 4) as usize;
        let name_len = u32_at(b, h + 8) as usize;
        assert_eq!(&b[h + 205..h + 208], &[0, 0, 0], "padding after altered");
        assert_eq!(
            &b[h + 233..h + 236],
            &[0, 0, 0],
            "padding after bonePositionSet"
        );
        assert_eq!(
            &b[h + 289..h + 292],
            &[0, 0, 0],
            "padding after isQuaternionRotation"
        );
        assert_eq!(&b[h + 302..h + 304], &[0, 0], "padding after notUsed2");
        let children = u32_at(b, h + 296) as usize;
        assert_eq!(u32_at(b, h + 292) as usize, children, "allocated children");
        at = h + 312 + name_len;
        for k in 0..weights {
            let w = f32_at(b, at + 4 * k);
            let v = u32_at(b, at + 4 * (weights + k)) as usize;
            assert!(v < vertices, "bone {bone} weight for vertex {v}");
            sums[v] += w;
        }
        at += 8 * weights + 4 * children;
    }
    assert_eq!(at, b.len(), "the layout accounts for every byte");
    (vertices, ni / 3, bones, sums)
}

#[test]
fn decimate_writes_a_tri_that_follows_the_layout_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m1.tri");
    let text = ok(&["decimate", "builtin:M1", "-o", s(&out), "--faces", "1200"]);
    assert!(text.contains("16000 -> 1200 triangles"), "{text}");
    assert!(text.contains("watertight manifold"), "{text}");
    assert!(text.contains("max error"), "{text}");
    assert!(text.contains("s simplifying"), "{text}");
    let bytes = std::fs::read(&out).unwrap();
    let (vertices, triangles, bones, sums) = walk_tri(&bytes);
    assert_eq!(triangles, 1200);
    assert_eq!(bones, 21);
    for (v, sum) in sums.iter().enumerate() {
        assert!((sum - 1.0).abs() < 1e-5, "vertex {v}: weights sum to {sum}");
    }
    // The reader agrees, and the surface is still closed.
    let model = io::tri::read(&out).unwrap();
    assert_eq!(model.mesh.vertex_count(), vertices);
    assert!(model.mesh.topology().is_watertight_manifold());
    assert!(model.mesh.signed_volume() > 0.0);
    assert!(model.rig.unwrap().skin.max_sum_error() < 1e-5);
}

#[test]
fn decimate_defaults_to_1200_triangles_and_tri() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("person");
    let text = ok(&["decimate", "builtin:F1", "-o", s(&out)]);
    assert!(text.contains("-> 1200 triangles"), "{text}");
    let model = io::tri::read(&dir.path().join("person.tri")).unwrap();
    assert_eq!(model.mesh.triangle_count(), 1200);
}

#[test]
fn decimate_help_has_examples() {
    let text = ok(&["decimate", "--help"]);
    assert!(text.contains("Examples:"), "{text}");
    assert!(
        text.contains("avatar decimate scan.ply -o person.tri"),
        "{text}"
    );
    assert!(text.contains("--max-error"), "{text}");
    assert!(text.contains("1200"), "{text}");
}

#[test]
fn decimate_to_other_formats_says_what_they_drop() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("m1.ply");
    let text = ok(&["decimate", "builtin:M1", "-o", s(&ply), "--ratio", "0.05"]);
    assert!(text.contains("16000 -> 800 triangles"), "{text}");
    assert!(text.contains("skeleton and skin weights"), "{text}");
    let m = io::ply::read(&ply).unwrap();
    assert_eq!(m.triangle_count(), 800);
    assert!(m.topology().is_watertight_manifold());
    let glb = dir.path().join("m1.glb");
    let text = ok(&["decimate", s(&ply), "-o", s(&glb), "--faces", "400"]);
    assert!(text.contains("800 -> 400 triangles"), "{text}");
    let m = io::glb::read(&glb).unwrap();
    assert_eq!(m.mesh.triangle_count(), 400);
}

#[test]
fn decimate_notes_a_target_above_the_input_and_a_non_manifold_input() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("box.ply");
    io::ply::write(
        &small,
        &Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0)),
        io::ply::PlyEncoding::Ascii,
    )
    .unwrap();
    let out = dir.path().join("box.tri");
    let text = ok(&["decimate", s(&small), "-o", s(&out), "--faces", "500"]);
    assert!(text.contains("returned unchanged"), "{text}");
    assert_eq!(io::tri::read(&out).unwrap().mesh.triangle_count(), 12);

    // Two boxes sharing an edge's worth of fin: a third triangle on one edge.
    let mut m = Mesh::cuboid(Point3::origin(), Vector3::new(100.0, 100.0, 100.0));
    for _ in 0..3 {
        m = subdivide(&m);
    }
    let (a, b) = (m.triangles[0][0], m.triangles[0][1]);
    m.positions.push(Point3::new(0.0, 0.0, 300.0));
    m.triangles.push([a, b, m.positions.len() as u32 - 1]);
    assert_eq!(m.topology().non_manifold_edges, 1);
    let fin = dir.path().join("fin.ply");
    io::ply::write(&fin, &m, io::ply::PlyEncoding::BinaryLittleEndian).unwrap();
    let text = ok(&["decimate", s(&fin), "-o", s(&out), "--faces", "100"]);
    assert!(text.contains("not manifold"), "{text}");
    assert!(text.contains("1 non-manifold edges"), "{text}");
}

#[test]
fn decimate_bad_input_gives_one_clear_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.tri");
    let header = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                  property float z\nelement face {F}\nproperty list uchar int vertex_indices\n\
                  end_header\n";
    let write = |name: &str, faces: usize, body: &str| {
        let p = dir.path().join(name);
        let text = header.replace("{F}", &faces.to_string()) + body;
        std::fs::write(&p, text).unwrap();
        p
    };
    let nan = write("nan.ply", 1, "0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n");
    let e = fails(&["decimate", s(&nan), "-o", s(&out)], "nan.ply");
    assert!(e.contains("non-finite"), "{e}");
    let range = write("range.ply", 1, "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n");
    let e = fails(&["decimate", s(&range), "-o", s(&out)], "range.ply");
    assert!(e.contains("vertex 7"), "{e}");
    let empty = write("empty.ply", 0, "0 0 0\n1 0 0\n0 1 0\n");
    let e = fails(&["decimate", s(&empty), "-o", s(&out)], "empty.ply");
    assert!(e.contains("empty mesh"), "{e}");
    fails(
        &[
            "decimate",
            s(&dir.path().join("missing.ply")),
            "-o",
            s(&out),
        ],
        "missing.ply",
    );
    fails(&["decimate", "builtin:M1", "-o", "x.stl"], "x.stl");
    fails(&["decimate", "builtin:Q9", "-o", s(&out)], "Q9");
    fails(
        &["decimate", "builtin:M1", "-o", s(&out), "--ratio", "1.5"],
        "--ratio",
    );
    fails(
        &["decimate", "builtin:M1", "-o", s(&out), "--max-error=-1"],
        "--max-error",
    );
    fails(
        &[
            "decimate",
            "builtin:M1",
            "-o",
            s(&out),
            "--pose-weight=-0.5",
        ],
        "--pose-weight",
    );
    assert!(!out.exists(), "nothing written on error");
    // Both targets at once is a usage error (clap's exit code 2).
    let both = avatar(&[
        "decimate",
        "builtin:M1",
        "-o",
        s(&out),
        "--faces",
        "10",
        "--ratio",
        "0.1",
    ]);
    assert_eq!(both.status.code(), Some(2));
}

#[test]
fn decimate_stops_at_the_maximum_error_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m1.tri");
    let text = ok(&[
        "decimate",
        "builtin:M1",
        "-o",
        s(&out),
        "--faces",
        "100",
        "--max-error",
        "0.5",
    ]);
    assert!(text.contains("maximum error"), "{text}");
    let m: Model = io::tri::read(&out).unwrap();
    assert!(m.mesh.triangle_count() > 100);
    assert!(m.mesh.topology().is_watertight_manifold());
}

/// Splits every triangle into four at its edge midpoints.
fn subdivide(mesh: &Mesh) -> Mesh {
    let mut positions = mesh.positions.clone();
    let mut mids = std::collections::HashMap::new();
    let mut triangles = Vec::new();
    for &[a, b, c] in &mesh.triangles {
        let mut mid = |x: u32, y: u32| {
            *mids.entry((x.min(y), x.max(y))).or_insert_with(|| {
                positions.push(nalgebra::center(
                    &positions[x as usize],
                    &positions[y as usize],
                ));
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
