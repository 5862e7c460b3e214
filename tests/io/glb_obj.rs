//! glTF binary (`.glb`) and OBJ: round trips, what other tools make of our files (the `gltf`
//! crate, the Khronos validator), and hostile input.

use avatar::body::{Joint, Model, Rig, Skeleton, SkinWeights};
use avatar::io::{glb, obj};
use avatar::mesh::Mesh;
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};
use serde_json::{Value, json};
use std::collections::HashMap;

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

fn assert_mentions(text: &str, parts: &[&str]) {
    for p in parts {
        assert!(text.contains(p), "'{text}' should mention '{p}'");
    }
}

fn rot(axis: Vector3<f32>, angle: f32) -> Matrix4<f32> {
    Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).to_homogeneous()
}

fn tr(x: f32, y: f32, z: f32) -> Matrix4<f32> {
    Matrix4::new_translation(&Vector3::new(x, y, z))
}

fn joint(name: &str, parent: Option<usize>, rest_local: Matrix4<f32>) -> Joint {
    Joint {
        name: name.into(),
        parent,
        rest_local,
        limits: None,
    }
}

/// A cuboid body with normals, colours and uvs.
fn dressed_cuboid() -> Mesh {
    let mut mesh = Mesh::cuboid(
        Point3::new(12.5, 1000.0, -3.25),
        Vector3::new(300.0, 2000.0, 200.0),
    );
    mesh.compute_normals();
    mesh.colors = Some(
        (0..mesh.vertex_count())
            .map(|i| [i as f32 / 7.0, 1.0 - i as f32 / 9.0, 0.25])
            .collect(),
    );
    mesh.uvs = Some(
        (0..mesh.vertex_count())
            .map(|i| [i as f32 / 8.0, (i % 3) as f32 / 3.0])
            .collect(),
    );
    mesh
}

/// The cuboid rigged with three joints in a tree (pelvis -> spine, pelvis -> l_hip), rotated
/// rest transforms, and mixed weights (one vertex with three awkward thirds).
fn rigged_cuboid() -> Model {
    let mesh = dressed_cuboid();
    let skeleton = Skeleton::new(vec![
        joint("pelvis", None, tr(0.0, 900.0, 0.0) * rot(Vector3::y(), 0.3)),
        joint(
            "spine",
            Some(0),
            tr(0.0, 150.0, 10.0) * rot(Vector3::new(1.0, 0.2, 0.0), 0.2),
        ),
        joint(
            "l_hip",
            Some(0),
            tr(90.0, -50.0, 0.0) * rot(Vector3::new(0.1, 0.3, 1.0), 2.5),
        ),
    ])
    .unwrap();
    let lists: Vec<Vec<(usize, f32)>> = (0..mesh.vertex_count())
        .map(|i| match i {
            0 => vec![(0, 1.0 / 3.0), (1, 1.0 / 3.0), (2, 1.0 / 3.0)],
            1 => vec![(2, 1.0)],
            i if i % 2 == 0 => vec![(0, 0.2 + i as f32 * 0.05), (1, 0.8 - i as f32 * 0.05)],
            i => vec![(0, 0.7), (2, 0.1 + i as f32 * 0.01)],
        })
        .collect();
    let skin = SkinWeights::from_lists(&lists, 0);
    Model {
        mesh,
        rig: Some(Rig::from_rest(skeleton, skin)),
    }
}

/// Two joints, the child with a non-uniform scale: written as a `matrix`, not TRS.
fn scaled_rig() -> Model {
    let mesh = Mesh::cuboid(
        Point3::new(0.0, 500.0, 0.0),
        Vector3::new(100.0, 1000.0, 100.0),
    );
    let scale = Matrix4::new_nonuniform_scaling(&Vector3::new(1.5, 0.5, 1.0));
    let skeleton = Skeleton::new(vec![
        joint("root", None, tr(0.0, 100.0, 0.0)),
        joint(
            "stretched",
            Some(0),
            tr(0.0, 400.0, 0.0) * rot(Vector3::z(), 0.4) * scale,
        ),
    ])
    .unwrap();
    let lists: Vec<Vec<(usize, f32)>> = (0..mesh.vertex_count())
        .map(|i| vec![(0, 0.5), (1, 0.5 + i as f32 * 0.1)])
        .collect();
    let skin = SkinWeights::from_lists(&lists, 0);
    Model {
        mesh,
        rig: Some(Rig::from_rest(skeleton, skin)),
    }
}

fn max_abs_diff(a: &Matrix4<f32>, b: &Matrix4<f32>) -> (f32, f32) {
    let mut rot = 0f32;
    let mut trans = 0f32;
    for r in 0..4 {
        for c in 0..4 {
            let d = (a[(r, c)] - b[(r, c)]).abs();
            if c == 3 && r < 3 {
                trans = trans.max(d);
            } else {
                rot = rot.max(d);
            }
        }
    }
    (trans, rot)
}

/// Per-vertex weights keyed by joint name, so that skeletons in different orders compare.
fn named_weights(model: &Model) -> Vec<HashMap<String, f32>> {
    let rig = model.rig.as_ref().unwrap();
    rig.skin
        .joints
        .iter()
        .zip(&rig.skin.weights)
        .map(|(j, w)| {
            let mut m = HashMap::new();
            for k in 0..4 {
                if w[k] > 0.0 {
                    let name = rig.skeleton.joints()[j[k] as usize].name.clone();
                    *m.entry(name).or_insert(0.0) += w[k];
                }
            }
            m
        })
        .collect()
}

fn assert_rigs_match(a: &Model, b: &Model) {
    let (ra, rb) = (a.rig.as_ref().unwrap(), b.rig.as_ref().unwrap());
    assert_eq!(ra.skeleton.len(), rb.skeleton.len());
    for (i, ja) in ra.skeleton.joints().iter().enumerate() {
        let k = rb.skeleton.find(&ja.name).expect("joint kept");
        let jb = &rb.skeleton.joints()[k];
        let parent_name =
            |r: &Rig, j: &Joint| j.parent.map(|p| r.skeleton.joints()[p].name.clone());
        assert_eq!(
            parent_name(ra, ja),
            parent_name(rb, jb),
            "parent of {}",
            ja.name
        );
        let (t, r) = max_abs_diff(&ja.rest_local, &jb.rest_local);
        assert!(t < 1e-3 && r < 1e-6, "rest of {}: {t} mm, {r}", ja.name);
        let (t, r) = max_abs_diff(&ra.inverse_bind[i], &rb.inverse_bind[k]);
        assert!(
            t < 1e-3 && r < 1e-6,
            "inverse bind of {}: {t} mm, {r}",
            ja.name
        );
    }
    let (wa, wb) = (named_weights(a), named_weights(b));
    assert_eq!(wa.len(), wb.len());
    for (v, (x, y)) in wa.iter().zip(&wb).enumerate() {
        assert_eq!(x.len(), y.len(), "vertex {v}: {x:?} vs {y:?}");
        for (name, w) in x {
            let got = y.get(name).copied().unwrap_or(0.0);
            assert!(
                (w - got).abs() < 1e-6,
                "vertex {v} joint {name}: {w} vs {got}"
            );
        }
    }
}

fn assert_meshes_match(a: &Mesh, b: &Mesh, tol_mm: f32) {
    assert_eq!(a.vertex_count(), b.vertex_count());
    assert_eq!(a.triangles, b.triangles);
    for (p, q) in a.positions.iter().zip(&b.positions) {
        assert!((p - q).norm() < tol_mm, "{p} vs {q}");
    }
    assert_eq!(a.normals.is_some(), b.normals.is_some());
    if let (Some(na), Some(nb)) = (&a.normals, &b.normals) {
        for (x, y) in na.iter().zip(nb) {
            assert!((x - y).norm() < 1e-6, "{x} vs {y}");
        }
    }
    assert_eq!(a.colors.is_some(), b.colors.is_some());
    if let (Some(ca), Some(cb)) = (&a.colors, &b.colors) {
        for (x, y) in ca.iter().zip(cb) {
            assert!((0..3).all(|k| (x[k] - y[k]).abs() < 1e-6), "{x:?} vs {y:?}");
        }
    }
    assert_eq!(a.uvs.is_some(), b.uvs.is_some());
    if let (Some(ua), Some(ub)) = (&a.uvs, &b.uvs) {
        for (x, y) in ua.iter().zip(ub) {
            assert!((0..2).all(|k| (x[k] - y[k]).abs() < 1e-6), "{x:?} vs {y:?}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GLB surgery: split a file into its JSON and BIN, edit, and put it back together.
// ---------------------------------------------------------------------------------------------

fn split_glb(bytes: &[u8]) -> (Value, Vec<u8>) {
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json: Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin = if bin_at < bytes.len() {
        let len = u32_at(bin_at);
        bytes[bin_at + 8..bin_at + 8 + len].to_vec()
    } else {
        Vec::new()
    };
    (json, bin)
}

fn pack_glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    if !b.is_empty() {
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&b);
    }
    out
}

/// Byte offset in the BIN chunk where an attribute's data starts.
fn attribute_offset(json: &Value, attr: &str) -> usize {
    let acc = json["meshes"][0]["primitives"][0]["attributes"][attr]
        .as_u64()
        .unwrap() as usize;
    let view = json["accessors"][acc]["bufferView"].as_u64().unwrap() as usize;
    json["bufferViews"][view]["byteOffset"]
        .as_u64()
        .unwrap_or(0) as usize
}

/// Edits a written file's JSON and BIN, returns the new bytes.
fn edited(model: &Model, edit: impl FnOnce(&mut Value, &mut Vec<u8>)) -> Vec<u8> {
    let (mut json, mut bin) = split_glb(&glb::to_bytes(model).unwrap());
    edit(&mut json, &mut bin);
    json["buffers"][0]["byteLength"] = json!(bin.len());
    pack_glb(&json, &bin)
}

// ---------------------------------------------------------------------------------------------
// GLB round trips
// ---------------------------------------------------------------------------------------------

#[test]
fn glb_rigged_cuboid_round_trips() {
    let model = rigged_cuboid();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rigged.glb");
    glb::write(&path, &model).unwrap();
    let back = glb::read(&path).unwrap();
    assert_meshes_match(&model.mesh, &back.mesh, 1e-3);
    assert_rigs_match(&model, &back);
    back.validate().unwrap();
    let sum_error = back.rig.as_ref().unwrap().skin.max_sum_error();
    assert!(sum_error < 1e-6, "{sum_error}");
}

#[test]
fn glb_scaled_joint_is_a_matrix_and_round_trips() {
    let model = scaled_rig();
    let bytes = glb::to_bytes(&model).unwrap();
    let (json, _) = split_glb(&bytes);
    assert!(
        json["nodes"][1]["matrix"].is_array(),
        "{}",
        json["nodes"][1]
    );
    assert!(json["nodes"][0]["matrix"].is_null(), "{}", json["nodes"][0]);
    let back = glb::parse(&bytes).unwrap();
    assert_meshes_match(&model.mesh, &back.mesh, 1e-3);
    assert_rigs_match(&model, &back);
}

#[test]
fn glb_unrigged_mesh_with_colours_round_trips() {
    let mut mesh = dressed_cuboid();
    mesh.normals = None;
    let model = Model::unrigged(mesh);
    let bytes = glb::to_bytes(&model).unwrap();
    let (json, _) = split_glb(&bytes);
    assert_eq!(json["nodes"].as_array().unwrap().len(), 1);
    assert!(json.get("skins").is_none());
    let back = glb::parse(&bytes).unwrap();
    assert!(back.rig.is_none());
    assert_meshes_match(&model.mesh, &back.mesh, 1e-3);
}

#[test]
fn glb_file_is_in_metres_with_the_spec_layout() {
    let model = rigged_cuboid();
    let bytes = glb::to_bytes(&model).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(u32::from_le_bytes(bytes[4..8].try_into().unwrap()), 2);
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let (json, bin) = split_glb(&bytes);
    assert_eq!(json["asset"]["version"], "2.0");
    assert_eq!(json["asset"]["generator"], "avatar");
    let pos = &json["accessors"][json["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize];
    // The cuboid spans y 0..2000 mm: 0..2 m.
    assert!(
        (pos["max"][1].as_f64().unwrap() - 2.0).abs() < 1e-6,
        "{pos}"
    );
    assert!(pos["min"][1].as_f64().unwrap().abs() < 1e-6, "{pos}");
    for v in json["bufferViews"].as_array().unwrap() {
        assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0, "{v}");
    }
    assert_eq!(
        json["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
        bin.len()
    );
    assert_eq!(json["nodes"][0]["translation"], json!([0.0, 0.9, 0.0]));
    assert_eq!(json["skins"][0]["skeleton"], json!(0));
    // The inverse-bind view has no target; vertex and index views do.
    let ibm = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
    let ibm_view = json["accessors"][ibm]["bufferView"].as_u64().unwrap() as usize;
    for (i, v) in json["bufferViews"].as_array().unwrap().iter().enumerate() {
        assert_eq!(v.get("target").is_none(), i == ibm_view, "{v}");
    }
}

#[test]
fn gltf_crate_opens_what_we_write() {
    let model = rigged_cuboid();
    let bytes = glb::to_bytes(&model).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let (doc, buffers, _images) = gltf::import_slice(&bytes).unwrap();
    assert_eq!(buffers.len(), 1);
    let skin = gltf.skins().next().expect("a skin");
    let names: Vec<&str> = skin.joints().map(|n| n.name().unwrap()).collect();
    assert_eq!(names, ["pelvis", "spine", "l_hip"]);
    let mesh_node = doc.nodes().find(|n| n.mesh().is_some()).unwrap();
    assert_eq!(mesh_node.skin().unwrap().index(), 0);
    let prim = mesh_node.mesh().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()].0[..]));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(positions.len(), 8);
    assert!((positions[0][1] - 0.0).abs() < 1e-6 && (positions[7][1] - 2.0).abs() < 1e-6);
    let weights: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    for w in weights {
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        assert!((sum - 1.0).abs() < 2e-7, "{w:?} sums to {sum}");
    }
}

// ---------------------------------------------------------------------------------------------
// GLB reader generality: files other tools write
// ---------------------------------------------------------------------------------------------

#[test]
fn glb_unskinned_node_transform_is_baked_in() {
    let model = Model::unrigged(Mesh::cuboid(
        Point3::origin(),
        Vector3::new(100.0, 100.0, 100.0),
    ));
    let bytes = edited(&model, |json, _| {
        json["nodes"][0]["translation"] = json!([1.0, 0.0, 0.0]);
        json["nodes"][0]["scale"] = json!([2.0, 2.0, 2.0]);
    });
    let back = glb::parse(&bytes).unwrap();
    for (p, q) in model.mesh.positions.iter().zip(&back.mesh.positions) {
        let want = Point3::new(2.0 * p.x + 1000.0, 2.0 * p.y, 2.0 * p.z);
        assert!((want - q).norm() < 1e-3, "{want} vs {q}");
    }
}

#[test]
fn glb_skin_joints_in_any_order_under_a_transformed_armature() {
    let model = rigged_cuboid();
    let bytes = edited(&model, |json, bin| {
        // Reverse the skin's joint list: JOINTS_0 values and inverse binds follow it.
        json["skins"][0]["joints"] = json!([2, 1, 0]);
        let at = attribute_offset(json, "JOINTS_0");
        for v in 0..8 {
            let w_at = attribute_offset(json, "WEIGHTS_0") + v * 16;
            for s in 0..4 {
                let o = at + v * 8 + s * 2;
                let w = f32::from_le_bytes(bin[w_at + s * 4..w_at + s * 4 + 4].try_into().unwrap());
                if w > 0.0 {
                    let j = u16::from_le_bytes([bin[o], bin[o + 1]]);
                    bin[o..o + 2].copy_from_slice(&(2 - j).to_le_bytes());
                }
            }
        }
        let ibm = json["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
        let view = json["accessors"][ibm]["bufferView"].as_u64().unwrap() as usize;
        let o = json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
        let mats: Vec<Vec<u8>> = (0..3)
            .map(|k| bin[o + 64 * k..o + 64 * (k + 1)].to_vec())
            .collect();
        for k in 0..3 {
            bin[o + 64 * k..o + 64 * (k + 1)].copy_from_slice(&mats[2 - k]);
        }
        // Put the root joint under a non-joint "Armature" node lifted by 0.5 m.
        let nodes = json["nodes"].as_array_mut().unwrap();
        nodes.push(json!({ "name": "Armature", "translation": [0.0, 0.5, 0.0], "children": [0] }));
        json["scenes"][0]["nodes"] = json!([3, 4]);
        json["skins"][0]["skeleton"] = json!(4);
    });
    let back = glb::parse(&bytes).unwrap();
    let mut want = model.clone();
    let rig = want.rig.as_mut().unwrap();
    let mut joints = rig.skeleton.joints().to_vec();
    joints[0].rest_local = tr(0.0, 500.0, 0.0) * joints[0].rest_local;
    rig.skeleton = Skeleton::new(joints).unwrap();
    assert_eq!(
        back.rig.as_ref().unwrap().skeleton.joints()[0].name,
        "pelvis"
    );
    assert_rigs_match(&want, &back);
    assert_meshes_match(&model.mesh, &back.mesh, 1e-3);
}

#[test]
fn glb_reads_normalised_u8_rgba_colours_and_concatenates_primitives() {
    let model = Model::unrigged(Mesh::cuboid(
        Point3::origin(),
        Vector3::new(10.0, 10.0, 10.0),
    ));
    let bytes = edited(&model, |json, bin| {
        let rgba: Vec<u8> = (0..8u8)
            .flat_map(|i| [i * 30, 255 - i * 30, 51, 255])
            .collect();
        let offset = bin.len();
        bin.extend_from_slice(&rgba);
        let views = json["bufferViews"].as_array_mut().unwrap();
        views.push(json!({ "buffer": 0, "byteOffset": offset, "byteLength": 32, "target": 34962 }));
        let view = views.len() - 1;
        let accs = json["accessors"].as_array_mut().unwrap();
        accs.push(
            json!({ "bufferView": view, "componentType": 5121, "normalized": true,
                          "count": 8, "type": "VEC4" }),
        );
        let acc = accs.len() - 1;
        json["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = json!(acc);
        // A second primitive: the same vertices without indices (sequential), and a points
        // primitive that must be skipped.
        let mut second = json["meshes"][0]["primitives"][0].clone();
        second.as_object_mut().unwrap().remove("indices");
        second["attributes"]
            .as_object_mut()
            .unwrap()
            .remove("COLOR_0");
        let mut points = second.clone();
        points["mode"] = json!(0);
        let prims = json["meshes"][0]["primitives"].as_array_mut().unwrap();
        prims.push(points);
        prims.push(second);
        // 8 vertices do not make whole triangles: use the first 6 only.
        let pos = json["meshes"][0]["primitives"][0]["attributes"]["POSITION"].clone();
        let mut six = json["accessors"][pos.as_u64().unwrap() as usize].clone();
        six["count"] = json!(6);
        let accs = json["accessors"].as_array_mut().unwrap();
        accs.push(six);
        let six = accs.len() - 1;
        json["meshes"][0]["primitives"][2]["attributes"]["POSITION"] = json!(six);
    });
    let back = glb::parse(&bytes).unwrap();
    assert_eq!(back.mesh.vertex_count(), 14);
    assert_eq!(back.mesh.triangle_count(), 14);
    assert_eq!(back.mesh.triangles[12], [8, 9, 10]);
    // Colours only on one of the two triangle primitives: dropped.
    assert!(back.mesh.colors.is_none());

    // With one primitive the colours come through as RGB in 0..1.
    let bytes = edited(&model, |json, bin| {
        let rgba: Vec<u8> = (0..8u8)
            .flat_map(|i| [i * 30, 255 - i * 30, 51, 128])
            .collect();
        let offset = bin.len();
        bin.extend_from_slice(&rgba);
        json["bufferViews"]
            .as_array_mut()
            .unwrap()
            .push(json!({ "buffer": 0, "byteOffset": offset, "byteLength": 32 }));
        let view = json["bufferViews"].as_array().unwrap().len() - 1;
        json["accessors"].as_array_mut().unwrap().push(json!({
            "bufferView": view, "componentType": 5121, "normalized": true, "count": 8,
            "type": "VEC4" }));
        let acc = json["accessors"].as_array().unwrap().len() - 1;
        json["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = json!(acc);
    });
    let back = glb::parse(&bytes).unwrap();
    let colors = back.mesh.colors.unwrap();
    assert!(
        (colors[3][0] - 90.0 / 255.0).abs() < 1e-6,
        "{:?}",
        colors[3]
    );
    assert!((colors[3][2] - 0.2).abs() < 1e-6, "{:?}", colors[3]);
}

// ---------------------------------------------------------------------------------------------
// GLB hostile input
// ---------------------------------------------------------------------------------------------

#[test]
fn glb_rejects_what_is_not_a_glb() {
    let e = err_text(glb::parse(b"ply\nformat ascii 1.0\nend_header\n"));
    assert_mentions(&e, &["not a GLB"]);
    let e = err_text(glb::parse(b""));
    assert_mentions(&e, &["too short"]);
    let mut bytes = glb::to_bytes(&rigged_cuboid()).unwrap();
    bytes[4] = 1;
    assert_mentions(&err_text(glb::parse(&bytes)), &["version 1"]);
}

#[test]
fn glb_rejects_truncated_files() {
    let bytes = glb::to_bytes(&rigged_cuboid()).unwrap();
    for cut in [11, 16, 30, bytes.len() / 2, bytes.len() - 1] {
        let e = err_text(glb::parse(&bytes[..cut]));
        assert!(
            e.contains("truncated") || e.contains("too short"),
            "cut {cut}: {e}"
        );
    }
    // A chunk that claims more than the file holds, inside a consistent header.
    let mut bad = bytes.clone();
    bad[12..16].copy_from_slice(&(bytes.len() as u32).to_le_bytes());
    assert_mentions(&err_text(glb::parse(&bad)), &["truncated", "chunk 0"]);
}

#[test]
fn glb_rejects_invalid_json() {
    let mut bytes = pack_glb(&json!({}), &[]);
    // Replace the JSON with garbage of the same length.
    let garbage = b"{nope";
    bytes.truncate(20);
    bytes.extend_from_slice(garbage);
    bytes.extend_from_slice(b"   ");
    let total = bytes.len() as u32;
    bytes[8..12].copy_from_slice(&total.to_le_bytes());
    bytes[12..16].copy_from_slice(&8u32.to_le_bytes());
    assert_mentions(&err_text(glb::parse(&bytes)), &["JSON"]);
    // Valid JSON, wrong shape.
    let bytes = pack_glb(&json!({ "asset": { "version": "2.0" }, "nodes": 3 }), &[]);
    assert_mentions(&err_text(glb::parse(&bytes)), &["JSON"]);
}

#[test]
fn glb_rejects_a_file_without_mesh() {
    let bytes = pack_glb(&json!({ "asset": { "version": "2.0" } }), &[]);
    assert_mentions(&err_text(glb::parse(&bytes)), &["no mesh"]);
    let bytes = edited(&rigged_cuboid(), |json, _| {
        json["meshes"][0]["primitives"][0]["mode"] = json!(1);
    });
    assert_mentions(&err_text(glb::parse(&bytes)), &["triangle mode"]);
}

#[test]
fn glb_rejects_accessors_out_of_range_or_of_the_wrong_type() {
    let model = rigged_cuboid();
    let bytes = edited(&model, |json, _| {
        let acc = json["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
            .as_u64()
            .unwrap() as usize;
        json["accessors"][acc]["count"] = json!(1_000_000_000u64);
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["POSITION", "runs past the end"],
    );
    let bytes = edited(&model, |json, _| {
        json["bufferViews"][0]["byteLength"] = json!(1u64 << 40);
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["runs past the end of buffer"],
    );
    let bytes = edited(&model, |json, _| {
        let acc = json["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
            .as_u64()
            .unwrap() as usize;
        json["accessors"][acc]["componentType"] = json!(5123);
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["POSITION", "expected F32 Vec3"],
    );
    let bytes = edited(&model, |json, _| {
        json["meshes"][0]["primitives"][0]["indices"] = json!(99);
    });
    assert_mentions(&err_text(glb::parse(&bytes)), &["invalid glTF"]);
    let bytes = edited(&model, |json, bin| {
        let acc = json["meshes"][0]["primitives"][0]["indices"]
            .as_u64()
            .unwrap() as usize;
        let view = json["accessors"][acc]["bufferView"].as_u64().unwrap() as usize;
        let o = json["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
        bin[o..o + 4].copy_from_slice(&40u32.to_le_bytes());
    });
    assert_mentions(&err_text(glb::parse(&bytes)), &["index 40", "8 vertices"]);
}

#[test]
fn glb_rejects_nan_positions() {
    let bytes = edited(&rigged_cuboid(), |json, bin| {
        let o = attribute_offset(json, "POSITION") + 4 * 3 * 2;
        bin[o..o + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["vertex 2", "non-finite position"],
    );
}

#[test]
fn glb_rejects_bad_joint_indices_and_negative_weights() {
    let model = rigged_cuboid();
    let bytes = edited(&model, |json, bin| {
        let o = attribute_offset(json, "JOINTS_0") + 8 * 3;
        bin[o..o + 2].copy_from_slice(&7u16.to_le_bytes());
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["vertex 3", "joint 7", "3 joints"],
    );
    let bytes = edited(&model, |json, bin| {
        let o = attribute_offset(json, "WEIGHTS_0") + 16 * 5;
        bin[o..o + 4].copy_from_slice(&(-0.5f32).to_le_bytes());
    });
    assert_mentions(
        &err_text(glb::parse(&bytes)),
        &["vertex 5", "skin weight -0.5"],
    );
}

#[test]
fn glb_rejects_external_buffers_and_names_the_file() {
    let bytes = edited(&rigged_cuboid(), |json, _| {
        json["buffers"][0]["uri"] = json!("model.bin");
    });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("external.glb");
    std::fs::write(&path, &bytes).unwrap();
    assert_mentions(
        &err_text(glb::read(&path)),
        &["external.glb", "URI", "model.bin"],
    );
    let e = err_text(glb::read(&dir.path().join("missing.glb")));
    assert_mentions(&e, &["missing.glb"]);
}

#[test]
fn glb_refuses_to_write_invalid_models() {
    let mut model = rigged_cuboid();
    model.mesh.positions[1].x = f32::NAN;
    assert_mentions(&err_text(glb::to_bytes(&model)), &["non-finite"]);
    let empty = Model::unrigged(Mesh::default());
    assert_mentions(&err_text(glb::to_bytes(&empty)), &["no vertices"]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.glb");
    assert_mentions(&err_text(glb::write(&path, &empty)), &["bad.glb"]);
    assert!(!path.exists());
}

/// A small deterministic generator, so that the mutation tests are reproducible.
fn lcg(state: &mut u64) -> u64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    *state >> 33
}

#[test]
fn glb_survives_mutated_bytes() {
    let bytes = glb::to_bytes(&rigged_cuboid()).unwrap();
    let json_end = 20 + u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut state = 7;
    for round in 0..3000 {
        let mut b = bytes.clone();
        for _ in 0..1 + round % 4 {
            // Half the mutations hit the JSON (digits and structure), half anywhere.
            let at = if lcg(&mut state).is_multiple_of(2) {
                20 + lcg(&mut state) as usize % (json_end - 20)
            } else {
                lcg(&mut state) as usize % b.len()
            };
            b[at] = match lcg(&mut state) % 3 {
                0 => b"0123456789"[lcg(&mut state) as usize % 10],
                1 => b"{}[],:\"-e"[lcg(&mut state) as usize % 9],
                _ => lcg(&mut state) as u8,
            };
        }
        // Must return, Ok or Err, without panicking.
        let _ = glb::parse(&b);
    }
}

/// Every number in the JSON, in turn, replaced by values that break assumptions (indices out of
/// range, zero counts, huge lengths, negative numbers).
#[test]
fn glb_survives_every_json_number_replaced() {
    fn numbers(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            Value::Number(_) => out.push(path.clone()),
            Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| {
                path.push(i.to_string());
                numbers(x, path, out);
                path.pop();
            }),
            Value::Object(o) => o.iter().for_each(|(k, x)| {
                path.push(k.clone());
                numbers(x, path, out);
                path.pop();
            }),
            _ => {}
        }
    }
    let (json, bin) = split_glb(&glb::to_bytes(&rigged_cuboid()).unwrap());
    let mut paths = Vec::new();
    numbers(&json, &mut Vec::new(), &mut paths);
    assert!(paths.len() > 50);
    for path in &paths {
        for value in [
            json!(0),
            json!(-1),
            json!(3),
            json!(99),
            json!(4294967295u64),
            json!(1e30),
        ] {
            let mut j = json.clone();
            let mut slot = &mut j;
            for key in path {
                slot = match key.parse::<usize>() {
                    Ok(i) if slot.is_array() => &mut slot[i],
                    _ => &mut slot[key.as_str()],
                };
            }
            *slot = value;
            // Must return, Ok or Err, without panicking.
            let _ = glb::parse(&pack_glb(&j, &bin));
        }
    }
}

#[test]
fn obj_survives_mutated_text() {
    let text = obj::to_string(&dressed_cuboid()).into_bytes();
    let mut state = 11;
    for round in 0..2000 {
        let mut t = text.clone();
        for _ in 0..1 + round % 4 {
            let at = lcg(&mut state) as usize % t.len();
            let alphabet = b"0123456789-/ \nfv.e";
            t[at] = alphabet[lcg(&mut state) as usize % alphabet.len()];
        }
        let _ = obj::parse_groups(&t);
        let _ = obj::parse(&t);
    }
}

// ---------------------------------------------------------------------------------------------
// The Khronos glTF validator
// ---------------------------------------------------------------------------------------------

#[test]
fn khronos_validator_accepts_what_we_write() {
    let dir = tempfile::tempdir().unwrap();
    let mut plain = dressed_cuboid();
    plain.normals = None;
    let cases = [
        ("rigged.glb", rigged_cuboid()),
        ("scaled.glb", scaled_rig()),
        ("unrigged.glb", Model::unrigged(dressed_cuboid())),
        ("plain.glb", Model::unrigged(plain)),
    ];
    for (name, model) in cases {
        let path = dir.path().join(name);
        glb::write(&path, &model).unwrap();
        let Some(report) = crate::common::gltf::validate(&path) else {
            return;
        };
        let issues = &report["issues"];
        let messages: Vec<String> = issues["messages"]
            .as_array()
            .map(|m| {
                m.iter()
                    .map(|x| {
                        format!(
                            "[{}] {} {}: {}",
                            x["severity"], x["code"], x["pointer"], x["message"]
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        println!(
            "{name}: {} infos, {} hints {messages:#?}",
            issues["numInfos"], issues["numHints"]
        );
        assert_eq!(issues["numErrors"], json!(0), "{name}: {messages:#?}");
        assert_eq!(issues["numWarnings"], json!(0), "{name}: {messages:#?}");
    }
}

// ---------------------------------------------------------------------------------------------
// OBJ
// ---------------------------------------------------------------------------------------------

/// A MakeHuman-like file: a body quad strip, a helper, and a joint cube with per-face uvs (so
/// that the loader duplicates its corners), vertex colours throughout.
const GROUPED_OBJ: &str = "\
# made by hand
mtllib missing.mtl
v 0 0 0 1 0 0
v 1 0 0 0 1 0
v 1 1 0 0 0 1
v 0 1 0 1 1 1
v 0 2 0 0.5 0.5 0.5
v 1 2 0 0.25 0.25 0.25
v 10 10 10 0 0 0
v 12 10 10 0 0 0
v 12 12 10 0 0 0
v 10 12 10 0 0 0
v 10 10 12 0 0 0
v 12 10 12 0 0 0
v 12 12 12 0 0 0
v 10 12 12 0 0 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
g body
usemtl skin
f 1 2 3 4
f 4 3 6 5
g helper-tongue
f 1 2 5
g joint-head
f 7/1 10/2 9/3 8/4
f 11/1 12/2 13/3 14/4
f 7/1 8/2 12/3 11/4
f 10/1 14/2 13/3 9/4
f 7/1 11/2 14/3 10/4
f 8/1 9/2 13/3 12/4
this line is garbage and ignored
";

#[test]
fn obj_groups_come_back_with_colours_and_centroids() {
    let groups = obj::parse_groups(GROUPED_OBJ.as_bytes()).unwrap();
    let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["body", "helper-tongue", "joint-head"]);
    let body = &groups[0].mesh;
    assert_eq!(body.vertex_count(), 6);
    assert_eq!(body.triangle_count(), 4);
    let colors = body.colors.as_ref().unwrap();
    let i = body
        .positions
        .iter()
        .position(|p| *p == Point3::new(1.0, 1.0, 0.0))
        .unwrap();
    assert_eq!(colors[i], [0.0, 0.0, 1.0]);
    assert_eq!(groups[1].mesh.triangle_count(), 1);
    let head = &groups[2].mesh;
    assert_eq!(head.triangle_count(), 12);
    assert!(head.uvs.is_some());
    let c = obj::group_centroid(&groups, "joint-head").unwrap();
    assert!((c - Point3::new(11.0, 11.0, 11.0)).norm() < 1e-6, "{c}");
    assert!(obj::group_centroid(&groups, "joint-nope").is_none());
}

#[test]
fn obj_read_merges_groups_and_keeps_shared_vertices() {
    // A closed cube whose faces are split over two groups.
    let mut text = String::new();
    for p in Mesh::cuboid(Point3::origin(), Vector3::new(2.0, 2.0, 2.0)).positions {
        text += &format!("v {} {} {}\n", p.x, p.y, p.z);
    }
    let cube = Mesh::cuboid(Point3::origin(), Vector3::new(2.0, 2.0, 2.0));
    for (k, t) in cube.triangles.iter().enumerate() {
        if k == 0 {
            text += "g front\n";
        }
        if k == 6 {
            text += "o back\n";
        }
        text += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cube.obj");
    std::fs::write(&path, &text).unwrap();
    let mesh = obj::read(&path).unwrap();
    assert_eq!(mesh.vertex_count(), 8);
    assert!(
        mesh.topology().is_watertight_manifold(),
        "{:?}",
        mesh.topology()
    );
    assert!((mesh.signed_volume() - 8.0).abs() < 1e-4);
    let groups = obj::read_groups(&path).unwrap();
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0].name, "front");
    assert_eq!(groups[1].name, "back");
}

/// Triangle-corner comparison: loaders may renumber vertices, corners must stay the same.
fn assert_same_corners(a: &Mesh, b: &Mesh) {
    assert_eq!(a.triangle_count(), b.triangle_count());
    for (ta, tb) in a.triangles.iter().zip(&b.triangles) {
        for k in 0..3 {
            let (i, j) = (ta[k] as usize, tb[k] as usize);
            assert_eq!(a.positions[i], b.positions[j]);
            if let (Some(x), Some(y)) = (&a.normals, &b.normals) {
                assert!((x[i] - y[j]).norm() < 1e-6);
            }
            if let (Some(x), Some(y)) = (&a.colors, &b.colors) {
                assert_eq!(x[i], y[j]);
            }
            if let (Some(x), Some(y)) = (&a.uvs, &b.uvs) {
                assert_eq!(x[i], y[j]);
            }
        }
    }
    assert_eq!(a.normals.is_some(), b.normals.is_some());
    assert_eq!(a.colors.is_some(), b.colors.is_some());
    assert_eq!(a.uvs.is_some(), b.uvs.is_some());
}

/// A file name, what to strip from the full mesh, and the first face line expected.
type Variant = (&'static str, fn(&mut Mesh), &'static str);

#[test]
fn obj_round_trips_every_attribute_combination() {
    let full = dressed_cuboid();
    let dir = tempfile::tempdir().unwrap();
    let variants: [Variant; 4] = [
        ("full.obj", |_| {}, "f 1/1/1 5/5/5 7/7/7"),
        ("normals.obj", |m| m.uvs = None, "f 1//1 5//5 7//7"),
        ("uvs.obj", |m| m.normals = None, "f 1/1 5/5 7/7"),
        (
            "bare.obj",
            |m| {
                m.normals = None;
                m.uvs = None;
                m.colors = None;
            },
            "f 1 5 7",
        ),
    ];
    for (name, strip, first_face) in variants {
        let mut mesh = full.clone();
        strip(&mut mesh);
        let text = obj::to_string(&mesh);
        assert!(text.contains(first_face), "{name}: {text}");
        if mesh.colors.is_some() {
            assert!(text.contains("v -137.5 0 -103.25 0 1 0.25\n"), "{text}");
        }
        let path = dir.path().join(name);
        obj::write(&path, &mesh).unwrap();
        let back = obj::read(&path).unwrap();
        assert_same_corners(&mesh, &back);
    }
}

#[test]
fn obj_rejects_face_indices_out_of_range() {
    let e = err_text(obj::parse_groups(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"));
    assert_mentions(&e, &["line 4", "vertex 9", "3 are defined"]);
    let e = err_text(obj::parse_groups(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//1 2//1 3//1\n",
    ));
    assert_mentions(&e, &["normal 1", "0 are defined"]);
    let e = err_text(obj::parse_groups(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"));
    assert_mentions(&e, &["vertex 0", "start at 1"]);
    let e = err_text(obj::parse_groups(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n"));
    assert_mentions(&e, &["vertex -4"]);
    let e = err_text(obj::parse_groups(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n"));
    assert_mentions(&e, &["line 4", "not an integer"]);
}

#[test]
fn obj_rejects_nan_coordinates() {
    let e = err_text(obj::parse(b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"));
    assert_mentions(&e, &["line 2", "non-finite"]);
    let e = err_text(obj::parse(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 inf 0\nf 1 2 3\n",
    ));
    assert_mentions(&e, &["line 4", "normal", "non-finite"]);
    // A homogeneous w that blows the coordinates up.
    let e = err_text(obj::parse(b"v 0 0 0\nv 1 0 0 1e-40\nv 0 1 0\nf 1 2 3\n"));
    assert_mentions(&e, &["non-finite position"]);
}

#[test]
fn obj_rejects_empty_files_and_garbage() {
    assert_mentions(&err_text(obj::parse_groups(b"")), &["no vertices"]);
    assert_mentions(
        &err_text(obj::parse(b"# only a comment\n")),
        &["no vertices"],
    );
    assert_mentions(&err_text(obj::parse(b"v 0 0 0\nv 1 1 1\n")), &["no faces"]);
    let e = err_text(obj::parse(b"v 0 0 zero\n"));
    assert_mentions(&e, &["line 1", "not a number"]);
    let e = err_text(obj::parse(b"v 0 0\n"));
    assert_mentions(&e, &["line 1", "3 numbers"]);
    // Binary junk: lines of noise are unknown keywords and ignored, so nothing is found.
    let junk: Vec<u8> = (0..4000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    assert!(obj::parse(&junk).is_err());
    // Unknown keywords among good lines are fine.
    let ok = obj::parse(b"hello world\nv 0 0 0\nv 1 0 0\nv 0 1 0\ns off\nf 1 2 3\n").unwrap();
    assert_eq!(ok.triangle_count(), 1);
}

#[test]
fn obj_read_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.obj");
    std::fs::write(&path, "v 0 0 0\nf 1 2 3\n").unwrap();
    assert_mentions(
        &err_text(obj::read(&path)),
        &["broken.obj", "line 2", "vertex 2"],
    );
    assert_mentions(&err_text(obj::read_groups(&path)), &["broken.obj"]);
    assert_mentions(
        &err_text(obj::read(&dir.path().join("nope.obj"))),
        &["nope.obj"],
    );
    let mut bad = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
    bad.triangles[0][0] = 99;
    let out = dir.path().join("bad.obj");
    assert_mentions(&err_text(obj::write(&out, &bad)), &["bad.obj", "vertex 99"]);
    assert!(!out.exists());
}
