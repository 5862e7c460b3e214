//! `.tri` (TRI version 10) and PLY: byte layouts, round trips, and hostile input.

use avatar::body::skeleton::translation;
use avatar::body::{Joint, JointLimits, Model, Rig, Skeleton, SkinWeights};
use avatar::io::ply::{self, PlyEncoding};
use avatar::io::tri;
use avatar::mesh::Mesh;
use nalgebra::{Matrix4, Point3, Vector3};
use std::collections::BTreeMap;

// ---------------------------------------------------------------------------------------------
// helpers

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}

fn f32_at(b: &[u8], off: usize) -> f32 {
    f32::from_le_bytes(b[off..off + 4].try_into().unwrap())
}

fn put_u32(b: &mut [u8], off: usize, v: u32) {
    b[off..off + 4].copy_from_slice(&v.to_le_bytes());
}

fn put_f32(b: &mut [u8], off: usize, v: f32) {
    b[off..off + 4].copy_from_slice(&v.to_le_bytes());
}

/// The 16 floats at `off`, row-major, as a matrix.
fn matrix_at(b: &[u8], off: usize) -> Matrix4<f32> {
    let v: Vec<f32> = (0..16).map(|k| f32_at(b, off + 4 * k)).collect();
    Matrix4::from_row_slice(&v)
}

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

fn assert_err_mentions<T: std::fmt::Debug>(r: anyhow::Result<T>, needles: &[&str]) {
    let e = err_text(r);
    for n in needles {
        assert!(e.contains(n), "error {e:?} does not mention {n:?}");
    }
}

/// A 1800 mm tall box on the floor, three joints up its middle, normals, colours and weights.
fn rigged_model() -> Model {
    let mut mesh = Mesh::cuboid(
        Point3::new(0.0, 900.0, 0.0),
        Vector3::new(300.0, 1800.0, 200.0),
    );
    mesh.compute_normals();
    mesh.colors = Some(
        (0..8)
            .map(|i| [i as f32 / 7.0, 0.5, 1.0 - i as f32 / 7.0])
            .collect(),
    );
    let spine_limits = JointLimits {
        min: [-0.5, -0.2, -1.5],
        max: [0.5, 0.5, 1.5],
    };
    let neck_limits = JointLimits {
        min: [-0.4, -0.3, 0.0],
        max: [0.4, 0.3, 0.0],
    };
    let skeleton = Skeleton::new(vec![
        Joint {
            name: "pelvis".into(),
            parent: None,
            rest_local: translation(0.0, 900.0, 0.0),
            limits: None,
        },
        Joint {
            name: "spine".into(),
            parent: Some(0),
            rest_local: translation(0.0, 300.0, 0.0)
                * Matrix4::new_rotation(Vector3::new(0.0, 0.0, 0.3)),
            limits: Some(spine_limits),
        },
        Joint {
            name: "neck".into(),
            parent: Some(1),
            rest_local: translation(0.0, 500.0, 10.0),
            limits: Some(neck_limits),
        },
    ])
    .unwrap();
    // Bottom vertices follow the pelvis only; top vertices split between spine and neck.
    let lists: Vec<Vec<(usize, f32)>> = mesh
        .positions
        .iter()
        .map(|p| {
            if p.y < 900.0 {
                vec![(0, 1.0)]
            } else {
                vec![(1, 0.25), (2, 0.75)]
            }
        })
        .collect();
    let skin = SkinWeights::from_lists(&lists, 0);
    Model {
        mesh,
        rig: Some(Rig::from_rest(skeleton, skin)),
    }
}

/// Walks the layout of `tri-format.md` independently of the reader: the start of every bone
/// header, and checks that the file ends exactly after the last bone.
fn bone_offsets(b: &[u8]) -> Vec<usize> {
    let floats_and_indices: usize = (24..44).step_by(4).map(|o| u32_at(b, o) as usize).sum();
    let mut at = 136 + u32_at(b, 12) as usize + 4 * floats_and_indices;
    let mut starts = Vec::new();
    for _ in 0..u32_at(b, 44) {
        starts.push(at);
        let weights = u32_at(b, at + 4) as usize;
        let name = u32_at(b, at + 8) as usize;
        let children = u32_at(b, at + 296) as usize;
        at += 312 + name + 8 * weights + 4 * children;
    }
    assert_eq!(at, b.len(), "file length differs from the spec's layout");
    starts
}

/// Per vertex, joint -> weight, for comparing skins whose slot order may differ.
fn weight_maps(skin: &SkinWeights) -> Vec<BTreeMap<u16, f32>> {
    skin.joints
        .iter()
        .zip(&skin.weights)
        .map(|(j, w)| {
            let mut m = BTreeMap::new();
            for k in 0..4 {
                if w[k] > 0.0 {
                    *m.entry(j[k]).or_insert(0.0) += w[k];
                }
            }
            m
        })
        .collect()
}

fn skinned_rest_positions(model: &Model) -> Vec<Point3<f32>> {
    let rig = model.rig.as_ref().unwrap();
    let globals = rig.skeleton.rest_globals();
    model
        .mesh
        .positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let mut m = Matrix4::zeros();
            for k in 0..4 {
                let j = rig.skin.joints[v][k] as usize;
                let w = rig.skin.weights[v][k];
                if w > 0.0 {
                    m += (globals[j] * rig.inverse_bind[j]) * w;
                }
            }
            m.transform_point(p)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// .tri: layout

#[test]
fn tri_header_fields_sit_at_the_spec_offsets() {
    let model = rigged_model();
    let b = tri::to_bytes(&model, "people/box.tri").unwrap();
    assert_eq!(&b[0..5], b"TRI3D");
    assert_eq!(&b[5..8], &[0, 0, 0]);
    assert_eq!(u32_at(&b, 8), 10, "triType");
    assert_eq!(u32_at(&b, 12), "people/box.tri".len() as u32, "nameSize");
    assert_eq!(u32_at(&b, 16), 4, "floatSize");
    assert_eq!(u32_at(&b, 20), 0, "drawType");
    assert_eq!(u32_at(&b, 24), 24, "numberOfVertices (floats)");
    assert_eq!(u32_at(&b, 28), 24, "numberOfNormals");
    assert_eq!(u32_at(&b, 32), 0, "numberOfTextureCoords");
    assert_eq!(u32_at(&b, 36), 24, "numberOfColors");
    assert_eq!(u32_at(&b, 40), 36, "numberOfIndices");
    assert_eq!(u32_at(&b, 44), 3, "numberOfBones");
    assert_eq!(u32_at(&b, 48), 0, "rootBone");
    for k in 0..16 {
        let expected = if k % 5 == 0 { 1.0 } else { 0.0 };
        assert_eq!(
            f32_at(&b, 52 + 4 * k),
            expected,
            "boneGlobalInverseTransform[{k}]"
        );
    }
    for off in (116..136).step_by(4) {
        assert_eq!(u32_at(&b, off), 0, "texture field at {off}");
    }
    assert_eq!(&b[136..136 + 14], b"people/box.tri");
    // First vertex, right after the name.
    let p0 = model.mesh.positions[0];
    assert_eq!(f32_at(&b, 150), p0.x);
    assert_eq!(f32_at(&b, 154), p0.y);
    assert_eq!(f32_at(&b, 158), p0.z);
}

#[test]
fn tri_bone_headers_sit_at_the_spec_offsets_and_length_matches_the_spec() {
    let model = rigged_model();
    let b = tri::to_bytes(&model, "box.tri").unwrap();
    let starts = bone_offsets(&b);
    assert_eq!(starts.len(), 3);

    // Root: the pelvis.
    let s = starts[0];
    assert_eq!(u32_at(&b, s), 0, "the root's parent is itself");
    assert_eq!(
        u32_at(&b, s + 4),
        4,
        "the four bottom vertices weight the pelvis"
    );
    assert_eq!(u32_at(&b, s + 8), 6, "boneNameSize");
    // Inverse bind of a joint at y = 900: translation -900 in element 7.
    for (k, expected) in [
        (3, 0.0),
        (7, -900.0),
        (11, 0.0),
        (0, 1.0),
        (15, 1.0),
        (12, 0.0),
    ] {
        assert_eq!(f32_at(&b, s + 12 + 4 * k), expected, "inverse bind [{k}]");
    }
    assert_eq!(
        matrix_at(&b, s + 76),
        Matrix4::identity(),
        "finalVertexTransformation"
    );
    assert_eq!(
        f32_at(&b, s + 140 + 4 * 7),
        900.0,
        "local transform translation y"
    );
    assert_eq!(b[s + 204], 0, "altered");
    assert_eq!(
        [
            f32_at(&b, s + 208),
            f32_at(&b, s + 216),
            f32_at(&b, s + 224)
        ],
        [0.0, 900.0, 0.0],
        "bone x, y, z"
    );
    assert_eq!(b[s + 232], 1, "bonePositionSet");
    assert_eq!(b[s + 285], 0, "rotationLimitsSet: the pelvis has no limits");
    assert_eq!(u32_at(&b, s + 292), 1, "allocatedNumberOfBoneChildren");
    assert_eq!(u32_at(&b, s + 296), 1, "numberOfBoneChildren");
    assert_eq!(&b[s + 312..s + 318], b"pelvis");
    let weights_at = s + 318;
    assert_eq!(f32_at(&b, weights_at), 1.0);
    let indices_at = weights_at + 4 * 4;
    let bottom: Vec<u32> = (0..4).map(|k| u32_at(&b, indices_at + 4 * k)).collect();
    let expected: Vec<u32> = (0..8u32)
        .filter(|&v| model.mesh.positions[v as usize].y < 900.0)
        .collect();
    assert_eq!(bottom, expected, "weight vertex indices are vertex numbers");
    assert_eq!(
        u32_at(&b, indices_at + 16),
        1,
        "the pelvis's child is the spine"
    );

    // The spine: parent 0, limits in min/max X/Y/Z, rotation values 0.
    let s = starts[1];
    assert_eq!(u32_at(&b, s), 0);
    assert_eq!(u32_at(&b, s + 4), 4);
    let rot: Vec<f32> = (0..12).map(|k| f32_at(&b, s + 236 + 4 * k)).collect();
    assert_eq!(
        rot,
        vec![
            -0.5, 0.0, 0.5, -0.2, 0.0, 0.5, -1.5, 0.0, 1.5, 0.0, 0.0, 0.0
        ]
    );
    assert_eq!(b[s + 284], 0, "rotationSet");
    assert_eq!(b[s + 285], 1, "rotationLimitsSet");
    let local = matrix_at(&b, s + 140);
    let expected = model.rig.as_ref().unwrap().skeleton.joints()[1].rest_local;
    assert_eq!(local, expected, "row-major local transform reads back");
    assert!(
        local[(0, 1)] < 0.0,
        "rotation about z puts -sin in row 0, column 1"
    );

    // The neck: a leaf.
    let s = starts[2];
    assert_eq!(u32_at(&b, s), 1);
    assert_eq!(u32_at(&b, s + 292), 0);
    assert_eq!(u32_at(&b, s + 296), 0);

    // Total length from the spec's formula.
    let n_floats = 24 + 24 + 24;
    let bones: usize = [("pelvis", 4, 1), ("spine", 4, 1), ("neck", 4, 0)]
        .iter()
        .map(|(name, w, c)| 312 + name.len() + 8 * w + 4 * c)
        .sum();
    assert_eq!(b.len(), 136 + 7 + 4 * n_floats + 4 * 36 + bones);
}

#[test]
fn tri_unrigged_model_writes_zero_bones() {
    let model = Model::unrigged(Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 2.0, 3.0)));
    let b = tri::to_bytes(&model, "m").unwrap();
    assert_eq!(u32_at(&b, 44), 0);
    assert_eq!(u32_at(&b, 28), 0, "no normals");
    assert_eq!(b.len(), 136 + 1 + 4 * 24 + 4 * 36);
    let back = tri::parse(&b).unwrap();
    assert_eq!(back, model);
}

// ---------------------------------------------------------------------------------------------
// .tri: round trips and readable variants

#[test]
fn tri_round_trip_keeps_mesh_skeleton_binds_and_weights() {
    let model = rigged_model();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("subject.tri");
    tri::write(&path, &model).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(
        &bytes[136..136 + 11],
        b"subject.tri",
        "name field is the file name"
    );
    let back = tri::read(&path).unwrap();

    assert_eq!(
        back.mesh, model.mesh,
        "positions, normals, colours, triangles exact"
    );
    let (a, b) = (model.rig.as_ref().unwrap(), back.rig.as_ref().unwrap());
    assert_eq!(a.skeleton, b.skeleton);
    assert_eq!(a.inverse_bind, b.inverse_bind);
    for (v, (wa, wb)) in weight_maps(&a.skin)
        .iter()
        .zip(weight_maps(&b.skin))
        .enumerate()
    {
        assert_eq!(
            wa.keys().collect::<Vec<_>>(),
            wb.keys().collect::<Vec<_>>(),
            "vertex {v}"
        );
        for (j, w) in wa {
            assert!(
                (w - wb[j]).abs() < 1e-6,
                "vertex {v} joint {j}: {w} vs {}",
                wb[j]
            );
        }
    }
}

#[test]
fn tri_reads_bones_stored_children_first_and_remaps_weights() {
    // Store the bones in the order neck, pelvis, spine by rewriting a file bone by bone.
    let model = rigged_model();
    let b = tri::to_bytes(&model, "x").unwrap();
    let starts = bone_offsets(&b);
    let chunk = |i: usize| b[starts[i]..*starts.get(i + 1).unwrap_or(&b.len())].to_vec();
    let (mut pelvis, mut spine, mut neck) = (chunk(0), chunk(1), chunk(2));
    // New ids: neck 0, pelvis 1, spine 2.
    put_u32(&mut pelvis, 0, 1);
    let children_at = pelvis.len() - 4;
    put_u32(&mut pelvis, children_at, 2);
    put_u32(&mut spine, 0, 1);
    let children_at = spine.len() - 4;
    put_u32(&mut spine, children_at, 0);
    put_u32(&mut neck, 0, 2);
    let mut file = b[..starts[0]].to_vec();
    put_u32(&mut file, 48, 1); // rootBone
    file.extend(neck);
    file.extend(pelvis);
    file.extend(spine);
    let back = tri::parse(&file).unwrap();
    let rig = back.rig.unwrap();
    let names: Vec<&str> = rig
        .skeleton
        .joints()
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    assert_eq!(names, ["pelvis", "spine", "neck"]);
    let a = model.rig.unwrap();
    assert_eq!(rig.inverse_bind, a.inverse_bind);
    assert_eq!(weight_maps(&rig.skin), weight_maps(&a.skin));
}

#[test]
fn tri_reads_an_unindexed_triangle_soup() {
    let mesh = Mesh {
        positions: (0..6).map(|i| Point3::new(i as f32, 0.0, 1.0)).collect(),
        ..Mesh::default()
    };
    let b = tri::to_bytes(&Model::unrigged(mesh), "soup").unwrap();
    assert_eq!(u32_at(&b, 40), 0, "no indices");
    let back = tri::parse(&b).unwrap();
    assert_eq!(back.mesh.triangles, vec![[0, 1, 2], [3, 4, 5]]);
    assert_eq!(back.mesh.positions.len(), 6);
}

#[test]
fn tri_unindexed_file_must_hold_whole_triangles() {
    let mesh = Mesh {
        positions: (0..4).map(|i| Point3::new(i as f32, 0.0, 1.0)).collect(),
        ..Mesh::default()
    };
    let b = tri::to_bytes(&Model::unrigged(mesh), "soup").unwrap();
    assert_err_mentions(
        tri::parse(&b),
        &["unindexed", "12 vertex floats", "multiple of 9"],
    );
}

#[test]
fn tri_unweighted_vertex_follows_the_root() {
    let model = rigged_model();
    let mut b = tri::to_bytes(&model, "x").unwrap();
    // Zero every pelvis weight: the bottom vertices then have no weight at all.
    let s = bone_offsets(&b)[0];
    for k in 0..4 {
        put_f32(&mut b, s + 318 + 4 * k, 0.0);
    }
    let rig = tri::parse(&b).unwrap().rig.unwrap();
    for (v, p) in model.mesh.positions.iter().enumerate() {
        if p.y < 900.0 {
            assert_eq!((rig.skin.joints[v][0], rig.skin.weights[v][0]), (0, 1.0));
        }
    }
}

#[test]
fn tri_global_inverse_transform_is_baked_into_the_roots() {
    let model = rigged_model();
    let mut b = tri::to_bytes(&model, "x").unwrap();
    // boneGlobalInverseTransform = translation (10, 0, -5): element 3 and 11, row-major.
    put_f32(&mut b, 52 + 4 * 3, 10.0);
    put_f32(&mut b, 52 + 4 * 11, -5.0);
    let back = tri::parse(&b).unwrap();
    let skinned = skinned_rest_positions(&back);
    for (p, q) in model.mesh.positions.iter().zip(&skinned) {
        let d = q - p;
        assert!(
            (d - Vector3::new(10.0, 0.0, -5.0)).norm() < 1e-3,
            "G * global * inverseBind * v moved {p} by {d}"
        );
    }
    assert_eq!(
        back.mesh.positions, model.mesh.positions,
        "the rest mesh is unchanged"
    );
}

#[test]
fn tri_skips_texture_data_and_drops_name_terminators() {
    let model = rigged_model();
    let mut b = tri::to_bytes(&model, "x").unwrap();
    put_u32(&mut b, 116, 2);
    put_u32(&mut b, 120, 2);
    put_u32(&mut b, 124, 3);
    assert_err_mentions(
        tri::parse(&b),
        &["texture data", "12 bytes", "0 bytes left"],
    );
    b.extend([7u8; 12]);
    assert_eq!(tri::parse(&b).unwrap(), model);

    // A writer that counts the terminator in boneNameSize.
    let b = tri::to_bytes(&model, "x").unwrap();
    let s = bone_offsets(&b)[2]; // the last bone: its name is followed by weights only
    let mut file = b[..s + 312 + 4].to_vec();
    put_u32(&mut file, s + 8, 5);
    file.push(0);
    file.extend_from_slice(&b[s + 312 + 4..]);
    let rig = tri::parse(&file).unwrap().rig.unwrap();
    assert_eq!(rig.skeleton.joints()[2].name, "neck");
}

#[test]
fn tri_invalid_utf8_bone_name_is_read_lossily() {
    let b0 = tri::to_bytes(&rigged_model(), "x").unwrap();
    let mut b = b0.clone();
    let s = bone_offsets(&b)[1];
    b[s + 312] = 0xff; // "spine" -> "\u{fffd}pine"
    let rig = tri::parse(&b).unwrap().rig.unwrap();
    assert_eq!(rig.skeleton.joints()[1].name, "\u{fffd}pine");
}

// ---------------------------------------------------------------------------------------------
// .tri: hostile input

#[test]
fn tri_truncated_anywhere_is_an_error_naming_the_end_of_the_file() {
    let b = tri::to_bytes(&rigged_model(), "box.tri").unwrap();
    let starts = bone_offsets(&b);
    let cuts = [
        0,
        3,
        100,
        135,
        136 + 3,
        136 + 7 + 50,
        starts[0] - 2,
        starts[0] + 100,
        starts[1] + 314,
        b.len() - 1,
    ];
    for cut in cuts {
        let e = err_text(tri::parse(&b[..cut]));
        assert!(
            e.contains("end of the file") || e.contains("too short") || e.contains("truncated"),
            "cut at {cut}: {e}"
        );
    }
    assert_err_mentions(tri::parse(&b[..100]), &["truncated", "100 bytes"]);
    assert_err_mentions(
        tri::parse(&b[..starts[0] + 100]),
        &["bone count 3 runs past the end", "100 bytes left"],
    );
    assert_err_mentions(
        tri::parse(&b[..starts[2] + 314]),
        &["bone 2 name (4 bytes)", "2 bytes left"],
    );
    assert_err_mentions(
        tri::parse(&b[..b.len() - 1]),
        &["bone 2 (neck)", "vertex indices"],
    );
}

#[test]
fn tri_rejects_wrong_magic() {
    let mut b = tri::to_bytes(&rigged_model(), "x").unwrap();
    b[0] = b'X';
    assert_err_mentions(tri::parse(&b), &["not a .tri file", "XRI3D"]);
}

#[test]
fn tri_rejects_another_version_saying_which() {
    let mut b = tri::to_bytes(&rigged_model(), "x").unwrap();
    put_u32(&mut b, 8, 9);
    assert_err_mentions(tri::parse(&b), &["version 9", "only version 10"]);
}

#[test]
fn tri_rejects_float_size_8() {
    let mut b = tri::to_bytes(&rigged_model(), "x").unwrap();
    put_u32(&mut b, 16, 8);
    assert_err_mentions(tri::parse(&b), &["floatSize is 8"]);
}

#[test]
fn tri_rejects_huge_counts_before_allocating() {
    let b0 = tri::to_bytes(&rigged_model(), "x").unwrap();
    let mut b = b0.clone();
    for off in [24, 28, 36] {
        put_u32(&mut b, off, 3_000_000_000);
    }
    assert_err_mentions(
        tri::parse(&b),
        &["vertices", "3000000000 values", "run past the end"],
    );

    let mut b = b0.clone();
    put_u32(&mut b, 40, 3_000_000_000);
    assert_err_mentions(tri::parse(&b), &["indices", "3000000000 values"]);

    let mut b = b0.clone();
    put_u32(&mut b, 44, 60_000);
    assert_err_mentions(tri::parse(&b), &["bone count 60000 runs past the end"]);

    let mut b = b0.clone();
    put_u32(&mut b, 44, 4_000_000_000);
    assert_err_mentions(tri::parse(&b), &["bone count 4000000000", "65536"]);

    let mut b = b0.clone();
    put_u32(&mut b, 12, 1_000_000);
    assert_err_mentions(
        tri::parse(&b),
        &["model name (1000000 bytes) runs past the end"],
    );

    let mut b = b0.clone();
    let s = bone_offsets(&b0)[0];
    put_u32(&mut b, s + 8, 1_000_000);
    assert_err_mentions(tri::parse(&b), &["bone 0 name", "runs past the end"]);

    let mut b = b0.clone();
    put_u32(&mut b, s + 4, 2_000_000_000);
    assert_err_mentions(
        tri::parse(&b),
        &["bone 0 (pelvis) weights", "2000000000 values"],
    );

    let mut b = b0.clone();
    put_u32(&mut b, s + 296, 2_000_000_000);
    assert_err_mentions(
        tri::parse(&b),
        &["bone 0 (pelvis) children", "run past the end"],
    );

    let mut b = b0;
    for off in [116, 120, 124] {
        put_u32(&mut b, off, u32::MAX);
    }
    assert_err_mentions(tri::parse(&b), &["texture"]);
}

#[test]
fn tri_rejects_inconsistent_attribute_counts() {
    let b0 = tri::to_bytes(&rigged_model(), "x").unwrap();
    let mut b = b0.clone();
    put_u32(&mut b, 24, 25);
    assert_err_mentions(tri::parse(&b), &["vertex float count 25", "multiple of 3"]);
    let mut b = b0.clone();
    put_u32(&mut b, 28, 12);
    assert_err_mentions(tri::parse(&b), &["12 normal floats for 24 vertex floats"]);
    let mut b = b0.clone();
    put_u32(&mut b, 36, 27);
    assert_err_mentions(tri::parse(&b), &["27 colour floats"]);
    let mut b = b0.clone();
    put_u32(&mut b, 32, 24);
    assert_err_mentions(
        tri::parse(&b),
        &["texture coordinate floats for 8 vertices", "16"],
    );
    let mut b = b0;
    put_u32(&mut b, 40, 35);
    assert_err_mentions(tri::parse(&b), &["index count 35"]);
}

#[test]
fn tri_rejects_index_out_of_range() {
    let mut b = tri::to_bytes(&rigged_model(), "x").unwrap();
    let indices_at = 136 + 1 + 4 * 72;
    put_u32(&mut b, indices_at + 4 * 7, 8);
    assert_err_mentions(
        tri::parse(&b),
        &["index 7 (triangle 2) is vertex 8", "only 8 vertices"],
    );
}

#[test]
fn tri_rejects_weight_vertex_out_of_range() {
    let mut b = tri::to_bytes(&rigged_model(), "x").unwrap();
    let s = bone_offsets(&b)[1];
    // spine: name 5 bytes, 4 weights, then the vertex indices.
    put_u32(&mut b, s + 312 + 5 + 16, 99);
    assert_err_mentions(
        tri::parse(&b),
        &["bone 1 (spine) weights vertex 99", "8 vertices"],
    );
}

#[test]
fn tri_rejects_parent_out_of_range_and_cycles() {
    let b0 = tri::to_bytes(&rigged_model(), "x").unwrap();
    let starts = bone_offsets(&b0);
    let mut b = b0.clone();
    put_u32(&mut b, starts[1], 7);
    assert_err_mentions(tri::parse(&b), &["bone hierarchy", "parent id 7"]);

    // pelvis -> neck -> spine -> pelvis: no root left.
    let mut b = b0.clone();
    put_u32(&mut b, starts[0], 2);
    assert_err_mentions(tri::parse(&b), &["cycle"]);

    let mut b = b0.clone();
    put_u32(&mut b, 48, 3);
    assert_err_mentions(tri::parse(&b), &["rootBone 3", "3 bones"]);

    let mut b = b0;
    put_u32(&mut b, starts[0] + 312 + 6 + 32, 5);
    assert_err_mentions(tri::parse(&b), &["bone 0 (pelvis) lists child 5"]);
}

#[test]
fn tri_rejects_nan_values() {
    let b0 = tri::to_bytes(&rigged_model(), "x").unwrap();
    let mut b = b0.clone();
    put_f32(&mut b, 137 + 4 * 9, f32::NAN);
    assert_err_mentions(tri::parse(&b), &["vertex 3 has a non-finite position"]);

    let mut b = b0.clone();
    put_f32(&mut b, 137 + 4 * 24, f32::INFINITY);
    assert_err_mentions(tri::parse(&b), &["vertex 0 has a non-finite normal"]);

    let s = bone_offsets(&b0)[1];
    let mut b = b0.clone();
    put_f32(&mut b, s + 140 + 4 * 5, f32::NAN);
    assert_err_mentions(tri::parse(&b), &["non-finite rest transform"]);

    let mut b = b0.clone();
    put_f32(&mut b, s + 12, f32::NAN);
    assert_err_mentions(
        tri::parse(&b),
        &["bone 1 (spine) has a non-finite inverse bind"],
    );

    let mut b = b0;
    put_f32(&mut b, 52, f32::NAN);
    assert_err_mentions(
        tri::parse(&b),
        &["boneGlobalInverseTransform is not finite"],
    );
}

#[test]
fn tri_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.tri");
    let mut b = tri::to_bytes(&rigged_model(), "broken.tri").unwrap();
    put_u32(&mut b, 8, 9);
    std::fs::write(&path, &b).unwrap();
    assert_err_mentions(tri::read(&path), &["broken.tri", "version 9"]);
    assert_err_mentions(tri::read(&dir.path().join("missing.tri")), &["missing.tri"]);
}

#[test]
fn tri_refuses_to_write_an_invalid_model() {
    let mut model = rigged_model();
    model.mesh.positions[2].y = f32::NAN;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.tri");
    assert_err_mentions(tri::write(&path, &model), &["bad.tri", "vertex 2"]);
    assert!(!path.exists());
}

// ---------------------------------------------------------------------------------------------
// PLY

fn coloured_cuboid() -> Mesh {
    let mut m = Mesh::cuboid(
        Point3::new(12.345, 1000.0, -250.5),
        Vector3::new(301.7, 1799.3, 199.9),
    );
    m.compute_normals();
    m.colors = Some(
        (0..8)
            .map(|i| [i as f32 / 7.0, 0.3, (7 - i) as f32 / 9.0])
            .collect(),
    );
    m
}

fn assert_colours_close(a: &Mesh, b: &Mesh) {
    let (ca, cb) = (a.colors.as_ref().unwrap(), b.colors.as_ref().unwrap());
    assert_eq!(ca.len(), cb.len());
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..3 {
            assert!((x[k] - y[k]).abs() <= 1.0 / 255.0, "{x:?} vs {y:?}");
        }
    }
}

#[test]
fn ply_binary_round_trip_is_exact_for_positions() {
    let mesh = coloured_cuboid();
    let bytes = ply::to_bytes(&mesh, PlyEncoding::BinaryLittleEndian);
    let text = String::from_utf8_lossy(&bytes);
    assert!(
        text.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{text}"
    );
    for line in [
        "property float x\n",
        "property float nz\n",
        "property uchar red\n",
        "property list uchar int vertex_indices\n",
        "element face 12\n",
    ] {
        assert!(text.contains(line), "header lacks {line:?}");
    }
    let back = ply::parse(&bytes).unwrap();
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.normals, mesh.normals);
    assert_eq!(back.triangles, mesh.triangles);
    assert_colours_close(&back, &mesh);
}

#[test]
fn ply_ascii_round_trip_through_a_file() {
    let mesh = coloured_cuboid();
    let dir = tempfile::tempdir().unwrap();
    for (encoding, name) in [
        (PlyEncoding::Ascii, "a.ply"),
        (PlyEncoding::BinaryLittleEndian, "b.ply"),
    ] {
        let path = dir.path().join(name);
        ply::write(&path, &mesh, encoding).unwrap();
        let back = ply::read(&path).unwrap();
        for (p, q) in mesh.positions.iter().zip(&back.positions) {
            assert!((p - q).norm() < 1e-3, "{name}: {p} vs {q}");
        }
        for (p, q) in mesh
            .normals
            .iter()
            .flatten()
            .zip(back.normals.iter().flatten())
        {
            assert!((p - q).norm() < 1e-6, "{name}: {p} vs {q}");
        }
        assert_eq!(back.triangles, mesh.triangles);
        assert_colours_close(&back, &mesh);
    }
    let plain = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
    let back = ply::parse(&ply::to_bytes(&plain, PlyEncoding::Ascii)).unwrap();
    assert_eq!(back, plain, "no normals or colours in, none out");
}

#[test]
fn ply_refuses_to_write_an_invalid_mesh() {
    let mut mesh = coloured_cuboid();
    mesh.triangles[0][0] = 99;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.ply");
    assert_err_mentions(
        ply::write(&path, &mesh, PlyEncoding::Ascii),
        &["bad.ply", "vertex 99"],
    );
    assert!(!path.exists());
}

const HAND_WRITTEN: &str = "ply
format ascii 1.0
comment made by hand
obj_info scanner 1
element vertex 4
property double x
property double y
property double z
property float confidence
property uchar red
property uchar green
property uchar blue
property uchar alpha
property list uchar float extra
element face 1
property uchar flags
property list uchar int vertex_index
property list uchar float texcoord
element edge 1
property int vertex1
property int vertex2
end_header
0 0 0 0.9 255 0 0 255 2 0.5 0.5
10 0 0 0.8 0 255 0 128 0
10 10 0 0.7 0 0 255 0 1 7
0 10 0 0.6 255 255 255 255 0
7 4 0 1 2 3 6 0 0 1 0 1 1
0 1
";

#[test]
fn ply_hand_written_ascii_with_extra_properties_and_a_quad() {
    let m = ply::parse(HAND_WRITTEN.as_bytes()).unwrap();
    assert_eq!(
        m.positions,
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(10.0, 10.0, 0.0),
            Point3::new(0.0, 10.0, 0.0),
        ]
    );
    assert_eq!(
        m.triangles,
        vec![[0, 1, 2], [0, 2, 3]],
        "the quad is fanned"
    );
    assert_eq!(
        m.colors.unwrap(),
        vec![
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, 1.0]
        ]
    );
    assert!(m.normals.is_none());
}

/// Writes values of the named PLY types in either byte order.
enum V {
    U8(u8),
    U16(u16),
    I16(i16),
    U32(u32),
    I32(i32),
    F32(f32),
    F64(f64),
}

fn encode(values: &[V], big_endian: bool) -> Vec<u8> {
    let mut out = Vec::new();
    macro_rules! put {
        ($v:expr) => {
            if big_endian {
                out.extend_from_slice(&$v.to_be_bytes())
            } else {
                out.extend_from_slice(&$v.to_le_bytes())
            }
        };
    }
    for v in values {
        match v {
            V::U8(x) => out.push(*x),
            V::U16(x) => put!(x),
            V::I16(x) => put!(x),
            V::U32(x) => put!(x),
            V::I32(x) => put!(x),
            V::F32(x) => put!(x),
            V::F64(x) => put!(x),
        }
    }
    out
}

fn binary_file(big_endian: bool) -> Vec<u8> {
    let format = if big_endian {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let header = format!(
        "ply\r\nformat {format} 1.0\r\nelement vertex 4\r\nproperty double x\r\n\
         property double y\r\nproperty double z\r\nproperty short quality\r\n\
         property float red\r\nproperty float green\r\nproperty float blue\r\n\
         property list int uchar junk\r\nelement face 1\r\n\
         property list ushort uint vertex_indices\r\nproperty int flags\r\nend_header\r\n"
    );
    let mut values = Vec::new();
    for (i, (x, y)) in [(0.0, 0.0), (1.5, 0.0), (1.5, 2.5), (0.0, 2.5)]
        .iter()
        .enumerate()
    {
        values.extend([V::F64(*x), V::F64(*y), V::F64(-3.25), V::I16(-7)]);
        values.extend([V::F32(0.25 * i as f32), V::F32(1.0), V::F32(0.0)]);
        values.extend([V::I32(2), V::U8(9), V::U8(9)]);
    }
    values.extend([
        V::U16(4),
        V::U32(3),
        V::U32(2),
        V::U32(1),
        V::U32(0),
        V::I32(-1),
    ]);
    let mut b = header.into_bytes();
    b.extend(encode(&values, big_endian));
    b
}

#[test]
fn ply_binary_of_either_byte_order_with_doubles_float_colours_and_odd_list_types() {
    for big_endian in [false, true] {
        let m = ply::parse(&binary_file(big_endian)).unwrap();
        assert_eq!(
            m.positions[2],
            Point3::new(1.5, 2.5, -3.25),
            "big endian {big_endian}"
        );
        assert_eq!(m.triangles, vec![[3, 2, 1], [3, 1, 0]]);
        assert_eq!(m.colors.as_ref().unwrap()[3], [0.75, 1.0, 0.0]);
    }
}

#[test]
fn ply_rejects_a_file_without_the_magic() {
    assert_err_mentions(
        ply::parse(b"plx\nformat ascii 1.0\nend_header\n"),
        &["not a PLY file"],
    );
    assert_err_mentions(ply::parse(b""), &["not a PLY file"]);
}

#[test]
fn ply_rejects_a_header_without_end_header() {
    let text = HAND_WRITTEN.replace("end_header\n", "");
    // The data lines then read as header lines; an unterminated header is what must be caught.
    let cut = &text[..text.find("element edge").unwrap()];
    assert_err_mentions(ply::parse(cut.as_bytes()), &["no end_header"]);
}

#[test]
fn ply_rejects_unknown_formats_types_and_keywords() {
    let t = "ply\nformat binary_middle_endian 1.0\nend_header\n";
    assert_err_mentions(
        ply::parse(t.as_bytes()),
        &["unknown format \"binary_middle_endian\""],
    );
    let t = "ply\nformat ascii 1.0\nelement vertex 1\nproperty quux x\nend_header\n1\n";
    assert_err_mentions(
        ply::parse(t.as_bytes()),
        &["line 4", "unknown property type \"quux\""],
    );
    let t = "ply\nformat ascii 1.0\nfrobnicate\nend_header\n";
    assert_err_mentions(ply::parse(t.as_bytes()), &["line 3", "unknown keyword"]);
    let t = "ply\nelement vertex 0\nend_header\n";
    assert_err_mentions(ply::parse(t.as_bytes()), &["no format line"]);
    let t = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n";
    assert_err_mentions(ply::parse(t.as_bytes()), &["no x, y and z"]);
}

#[test]
fn ply_rejects_counts_that_run_past_the_data() {
    let t = "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n\
             property float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
    assert_err_mentions(
        ply::parse(t.as_bytes()),
        &[
            "element vertex",
            "count 1000000000 runs past the end",
            "4 bytes left",
        ],
    );
    let t = "ply\nformat ascii 1.0\nelement vertex 1000000\n\
             property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
    assert_err_mentions(
        ply::parse(t.as_bytes()),
        &[
            "element vertex",
            "count 1000000 runs past the end",
            "3 values left",
        ],
    );
    // A list count far beyond the data.
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                  property float y\nproperty float z\nelement face 1\n\
                  property list int int vertex_indices\nend_header\n"
        .to_vec();
    b.extend([0u8; 36]);
    b.extend(i32::MAX.to_le_bytes());
    b.extend(0u32.to_le_bytes());
    assert_err_mentions(
        ply::parse(&b),
        &["face 0", "count 2147483647 runs past the end"],
    );
    // Truncated in the middle of a record.
    let whole = ply::to_bytes(&coloured_cuboid(), PlyEncoding::BinaryLittleEndian);
    for cut in [whole.len() - 1, whole.len() - 13, whole.len() - 100] {
        assert_err_mentions(ply::parse(&whole[..cut]), &["runs past the end"]);
    }
    let ascii = ply::to_bytes(&coloured_cuboid(), PlyEncoding::Ascii);
    let cut = String::from_utf8(ascii).unwrap();
    let cut = &cut[..cut.len() - 4];
    assert_err_mentions(
        ply::parse(cut.as_bytes()),
        &[
            "face 11 property vertex_indices",
            "runs past the end",
            "1 values left",
        ],
    );
}

#[test]
fn ply_rejects_bad_faces() {
    let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
                end_header\n0 0 0\n1 0 0\n0 1 0\n";
    assert_err_mentions(
        ply::parse(format!("{head}3 0 1 5\n").as_bytes()),
        &["face 0 uses vertex 5", "only 3 vertices"],
    );
    assert_err_mentions(
        ply::parse(format!("{head}3 0 1 -1\n").as_bytes()),
        &["face 0 uses vertex -1"],
    );
    assert_err_mentions(
        ply::parse(format!("{head}2 0 1\n").as_bytes()),
        &["face 0 has 2 vertices", "at least 3"],
    );
    assert_err_mentions(
        ply::parse(format!("{head}0\n").as_bytes()),
        &["face 0 has 0 vertices"],
    );
    let no_list = head.replace(
        "property list uchar int vertex_indices",
        "property int thing",
    );
    assert_err_mentions(
        ply::parse(format!("{no_list}3\n").as_bytes()),
        &["face has no vertex_indices list"],
    );
}

#[test]
fn ply_rejects_nan_and_unparsable_tokens() {
    let head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
                property float z\nend_header\n";
    assert_err_mentions(
        ply::parse(format!("{head}0 0 0\nnan 1 2\n").as_bytes()),
        &["vertex 1 has a non-finite position"],
    );
    assert_err_mentions(
        ply::parse(format!("{head}0 0 0\n1 abc 2\n").as_bytes()),
        &["line 9", "vertex 1 property y is \"abc\", not a number"],
    );
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n\
                  property float y\nproperty float z\nend_header\n"
        .to_vec();
    b.extend(1.0f32.to_le_bytes());
    b.extend(f32::INFINITY.to_le_bytes());
    b.extend(1.0f32.to_le_bytes());
    assert_err_mentions(ply::parse(&b), &["vertex 0 has a non-finite position"]);
    let t = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
             end_header\n0 0 0\n3 0 0.5 0\n";
    assert_err_mentions(ply::parse(t.as_bytes()), &["is \"0.5\", not an integer"]);
}

#[test]
fn ply_read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scan.ply");
    std::fs::write(&path, "ply\nformat ascii 1.0\nelement vertex 5\n").unwrap();
    assert_err_mentions(ply::read(&path), &["scan.ply", "no end_header"]);
    assert_err_mentions(ply::read(&dir.path().join("nope.ply")), &["nope.ply"]);
}
