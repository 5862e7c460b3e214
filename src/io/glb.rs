//! glTF 2.0 binary (`.glb`): one mesh, optionally skinned with one skin whose joints are nodes.
//!
//! Millimetres in memory, metres in the file (glTF's unit): positions, joint translations and
//! inverse bind translations are divided by 1000 on writing and multiplied on reading.
//! Texture coordinates are kept in memory with the OBJ convention (origin at the bottom-left,
//! v up); glTF puts the origin at the top-left, so v is flipped (`1 - v`) both ways.
//!
//! The writer is hand-made so that its output passes the Khronos glTF validator without errors
//! or warnings; the reader goes through the `gltf` crate, after checking the GLB container and
//! every accessor it reads against the bytes that are really there (the crate's readers panic on
//! out-of-range or mistyped accessors).

use crate::body::{Joint, Model, Rig, Skeleton, SkinWeights};
use crate::geom::transform::is_rigid;
use crate::mesh::Mesh;
use anyhow::{Context, Result, anyhow, bail};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use gltf::{Semantic, buffer::Source, scene::Transform};
use nalgebra::{Matrix3, Matrix4, Point3, Quaternion, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::path::Path;

const MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const HEADER_BYTES: usize = 12;
const CHUNK_HEADER_BYTES: usize = 8;

/// Millimetres per metre.
const MM_PER_M: f64 = 1000.0;

const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const TRIANGLES: u32 = 4;

// ---------------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------------

/// Writes `model` as a `.glb` file (atomically).
pub fn write(path: &Path, model: &Model) -> Result<()> {
    let bytes = to_bytes(model).with_context(|| format!("{}", path.display()))?;
    crate::io::atomic::write_bytes(path, &bytes)
}

/// The BIN chunk and the JSON descriptions of its views and accessors, built together so that
/// offsets and lengths cannot disagree.
#[derive(Default)]
struct BinBuilder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl BinBuilder {
    /// Appends a buffer view (4-byte aligned) and returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({
            "buffer": 0,
            "byteOffset": self.bin.len(),
            "byteLength": bytes.len(),
        });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// Appends a tightly packed accessor over a new view and returns the accessor's index.
    fn accessor(
        &mut self,
        bytes: &[u8],
        target: Option<u32>,
        component_type: u32,
        count: usize,
        kind: &str,
    ) -> usize {
        let view = self.view(bytes, target);
        self.accessors.push(json!({
            "bufferView": view,
            "componentType": component_type,
            "count": count,
            "type": kind,
        }));
        self.accessors.len() - 1
    }
}

fn f32_bytes<const N: usize>(items: impl Iterator<Item = [f32; N]>) -> Vec<u8> {
    items
        .flat_map(|a| a.into_iter().flat_map(f32::to_le_bytes))
        .collect()
}

/// An f32 as the f64 with the same shortest decimal form, so that the JSON reads `0.9` rather
/// than `0.8999999761581421` and still parses back to the same f32.
fn short(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

/// A millimetre transform as the metre transform glTF wants.
fn to_metres(m: &Matrix4<f32>) -> Matrix4<f64> {
    let mut m = m.cast::<f64>();
    for r in 0..3 {
        m[(r, 3)] /= MM_PER_M;
    }
    m
}

/// A metre transform from the file as the millimetre transform the project uses.
fn to_mm(m: &Matrix4<f64>) -> Matrix4<f32> {
    let mut m = *m;
    for r in 0..3 {
        m[(r, 3)] *= MM_PER_M;
    }
    m.cast::<f32>()
}

/// An affine matrix with its last row made exactly 0 0 0 1 when it is that up to rounding (the
/// validator checks it exactly), as glTF's column-major 16 numbers.
fn column_major(m: &Matrix4<f64>) -> Vec<f32> {
    let mut m = m.cast::<f32>();
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)] - 1.0];
    if last.iter().all(|v| v.abs() < 1e-6) {
        m[(3, 0)] = 0.0;
        m[(3, 1)] = 0.0;
        m[(3, 2)] = 0.0;
        m[(3, 3)] = 1.0;
    }
    m.as_slice().to_vec()
}

/// A joint's rest transform as node properties: TRS when it is rigid, `matrix` otherwise.
fn node_transform(rest_local_mm: &Matrix4<f32>, node: &mut Value) {
    let m = to_metres(rest_local_mm);
    if is_rigid(&m, 1e-5) {
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let q = UnitQuaternion::from_matrix(&r);
        let mut q = [q.i as f32, q.j as f32, q.k as f32, q.w as f32];
        let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
        q.iter_mut().for_each(|c| *c /= n);
        let t = [m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32];
        if t != [0.0; 3] {
            node["translation"] = json!(t.map(short));
        }
        if q != [0.0, 0.0, 0.0, 1.0] {
            node["rotation"] = json!(q.map(short));
        }
    } else {
        let m: Vec<f64> = column_major(&m).into_iter().map(short).collect();
        node["matrix"] = json!(m);
    }
}

/// One vertex's influences for JOINTS_0/WEIGHTS_0: duplicate joints merged, unused slots joint 0
/// with weight 0, and weights renormalised in f32 so that their sum is 1 to the last bit the
/// validator can see.
fn vertex_influences(joints: &[u16; 4], weights: &[f32; 4]) -> ([u16; 4], [f32; 4]) {
    let mut j = [0u16; 4];
    let mut w = [0f32; 4];
    let mut used = 0;
    for (&joint, &weight) in joints.iter().zip(weights) {
        if weight <= 0.0 {
            continue;
        }
        match j[..used].iter().position(|&x| x == joint) {
            Some(k) => w[k] += weight,
            None => {
                j[used] = joint;
                w[used] = weight;
                used += 1;
            }
        }
    }
    if used == 0 {
        // An unweighted vertex follows the first root, as SkinWeights::from_lists does.
        return ([0; 4], [1.0, 0.0, 0.0, 0.0]);
    }
    let total: f32 = w.iter().sum();
    w.iter_mut().for_each(|x| *x /= total);
    // Push the rounding residual into the largest weight until the f64 sum is as close to 1 as
    // f32 weights allow.
    let largest = (0..used)
        .max_by(|&a, &b| w[a].total_cmp(&w[b]))
        .unwrap_or(0);
    for _ in 0..4 {
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        let residual = 1.0 - sum;
        if residual == 0.0 {
            break;
        }
        w[largest] = (w[largest] as f64 + residual) as f32;
    }
    (j, w)
}

/// A motion of a model's skeleton: every joint's local transform (mm, rigid) at each time.
#[derive(Debug, Clone)]
pub struct JointAnimation {
    pub name: String,
    pub times_s: Vec<f32>,
    /// `[frame][joint]`, the joint's transform in its parent's frame (the root's in the world).
    pub locals: Vec<Vec<Matrix4<f32>>>,
}

/// Writes `model` with `animation` as node translation and rotation channels (linear).
pub fn write_animated(path: &Path, model: &Model, animation: &JointAnimation) -> Result<()> {
    crate::io::atomic::write_bytes(path, &to_bytes_with(model, Some(animation))?)
}

/// Serialises `model` as GLB bytes.
pub fn to_bytes(model: &Model) -> Result<Vec<u8>> {
    to_bytes_with(model, None)
}

/// The animation's samplers and channels: per joint one translation (metres) and one rotation
/// (unit quaternion, each kept in the hemisphere of the one before so linear blending turns the
/// short way) over one shared time accessor.
fn animation_json(b: &mut BinBuilder, a: &JointAnimation, joints: usize) -> Result<Value> {
    let frames = a.times_s.len();
    if frames == 0 || a.locals.len() != frames || a.locals.iter().any(|f| f.len() != joints) {
        bail!(
            "the animation has {frames} times, {} frames, and frames of another joint count than the skeleton's {joints}",
            a.locals.len()
        );
    }
    if a.times_s.windows(2).any(|w| w[1] <= w[0]) || a.times_s.iter().any(|t| !t.is_finite()) {
        bail!("the animation's times must be finite and increasing");
    }
    let times = b.accessor(
        &f32_bytes(a.times_s.iter().map(|&t| [t])),
        None,
        FLOAT,
        frames,
        "SCALAR",
    );
    b.accessors[times]["min"] = json!([f64::from(a.times_s[0])]);
    b.accessors[times]["max"] = json!([f64::from(a.times_s[frames - 1])]);
    let (mut samplers, mut channels) = (Vec::new(), Vec::new());
    for j in 0..joints {
        let mut t = Vec::with_capacity(frames);
        let mut q: Vec<[f32; 4]> = Vec::with_capacity(frames);
        for f in 0..frames {
            let m = to_metres(&a.locals[f][j]);
            t.push([m[(0, 3)] as f32, m[(1, 3)] as f32, m[(2, 3)] as f32]);
            let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
            let u = UnitQuaternion::from_matrix(&r);
            let mut c = [u.i as f32, u.j as f32, u.k as f32, u.w as f32];
            let n = c.iter().map(|x| x * x).sum::<f32>().sqrt();
            c.iter_mut().for_each(|x| *x /= n);
            if let Some(prev) = q.last()
                && prev.iter().zip(&c).map(|(a, b)| a * b).sum::<f32>() < 0.0
            {
                c.iter_mut().for_each(|x| *x = -*x);
            }
            q.push(c);
        }
        let ta = b.accessor(&f32_bytes(t.into_iter()), None, FLOAT, frames, "VEC3");
        let qa = b.accessor(&f32_bytes(q.into_iter()), None, FLOAT, frames, "VEC4");
        for (acc, path) in [(ta, "translation"), (qa, "rotation")] {
            channels
                .push(json!({ "sampler": samplers.len(), "target": { "node": j, "path": path } }));
            samplers.push(json!({ "input": times, "output": acc, "interpolation": "LINEAR" }));
        }
    }
    Ok(json!({ "name": a.name, "samplers": samplers, "channels": channels }))
}

fn to_bytes_with(model: &Model, animation: Option<&JointAnimation>) -> Result<Vec<u8>> {
    model.validate().context("cannot write an invalid model")?;
    let mesh = &model.mesh;
    let n = mesh.vertex_count();
    if n == 0 {
        bail!("the mesh has no vertices: glTF cannot hold an empty mesh");
    }
    if mesh.triangles.is_empty() {
        bail!("the mesh has no triangles: a glTF triangle primitive needs at least one");
    }
    if n > u32::MAX as usize {
        bail!("{n} vertices are more than 32-bit glTF indices can address");
    }
    let mut b = BinBuilder::default();
    let mut attributes = serde_json::Map::new();

    // POSITION, metres; min/max are required and must match the f32 data exactly, so they are
    // taken from the written values and printed as the f64 of those f32.
    let pos_m: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|p| [p.x / 1000.0, p.y / 1000.0, p.z / 1000.0])
        .collect();
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in &pos_m {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let acc = b.accessor(
        &f32_bytes(pos_m.iter().copied()),
        Some(ARRAY_BUFFER),
        FLOAT,
        n,
        "VEC3",
    );
    b.accessors[acc]["min"] = json!(min.map(f64::from));
    b.accessors[acc]["max"] = json!(max.map(f64::from));
    attributes.insert("POSITION".into(), json!(acc));

    if let Some(normals) = &mesh.normals {
        // The validator wants unit length: renormalise in f32, and give degenerate normals +Y.
        let unit = normals.iter().map(|v| {
            let len = v.norm();
            if len.is_finite() && len > 1e-12 {
                let u = v / len;
                [u.x, u.y, u.z]
            } else {
                [0.0, 1.0, 0.0]
            }
        });
        let acc = b.accessor(&f32_bytes(unit), Some(ARRAY_BUFFER), FLOAT, n, "VEC3");
        attributes.insert("NORMAL".into(), json!(acc));
    }
    if let Some(colors) = &mesh.colors {
        if let Some(i) = colors.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            bail!("vertex {i} has a non-finite colour {:?}", colors[i]);
        }
        // Float colours must lie in 0..1 (the validator checks).
        let clamped = colors.iter().map(|c| c.map(|v| v.clamp(0.0, 1.0)));
        let acc = b.accessor(&f32_bytes(clamped), Some(ARRAY_BUFFER), FLOAT, n, "VEC3");
        attributes.insert("COLOR_0".into(), json!(acc));
    }
    if let Some(uvs) = &mesh.uvs {
        if let Some(i) = uvs.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            bail!("vertex {i} has non-finite texture coordinates {:?}", uvs[i]);
        }
        let flipped = uvs.iter().map(|&[u, v]| [u, 1.0 - v]);
        let acc = b.accessor(&f32_bytes(flipped), Some(ARRAY_BUFFER), FLOAT, n, "VEC2");
        attributes.insert("TEXCOORD_0".into(), json!(acc));
    }
    if let Some(rig) = &model.rig {
        if rig.skeleton.len() > usize::from(u16::MAX) + 1 {
            bail!(
                "{} joints are more than 16-bit JOINTS_0 can address",
                rig.skeleton.len()
            );
        }
        let (joints, weights): (Vec<[u16; 4]>, Vec<[f32; 4]>) = rig
            .skin
            .joints
            .iter()
            .zip(&rig.skin.weights)
            .map(|(j, w)| vertex_influences(j, w))
            .unzip();
        let joint_bytes: Vec<u8> = joints
            .iter()
            .flat_map(|j| j.iter().flat_map(|x| x.to_le_bytes()))
            .collect();
        let acc = b.accessor(&joint_bytes, Some(ARRAY_BUFFER), UNSIGNED_SHORT, n, "VEC4");
        attributes.insert("JOINTS_0".into(), json!(acc));
        let acc = b.accessor(
            &f32_bytes(weights.into_iter()),
            Some(ARRAY_BUFFER),
            FLOAT,
            n,
            "VEC4",
        );
        attributes.insert("WEIGHTS_0".into(), json!(acc));
    }

    let index_bytes: Vec<u8> = mesh
        .triangles
        .iter()
        .flat_map(|t| t.iter().flat_map(|i| i.to_le_bytes()))
        .collect();
    let indices = b.accessor(
        &index_bytes,
        Some(ELEMENT_ARRAY_BUFFER),
        UNSIGNED_INT,
        mesh.triangles.len() * 3,
        "SCALAR",
    );

    let mut nodes = Vec::new();
    let mut scene_nodes = Vec::new();
    let mut mesh_node = json!({ "name": "avatar", "mesh": 0 });
    let mut skins = Vec::new();
    let mut animations = Vec::new();
    if animation.is_some() && model.rig.is_none() {
        bail!("an animation needs the model's skeleton: the model has no rig");
    }
    if let Some(rig) = &model.rig {
        let joints = rig.skeleton.joints();
        let children = rig.skeleton.children();
        for (i, joint) in joints.iter().enumerate() {
            let mut node = json!({ "name": joint.name });
            node_transform(&joint.rest_local, &mut node);
            if !children[i].is_empty() {
                node["children"] = json!(children[i]);
            }
            nodes.push(node);
        }
        let roots: Vec<usize> = (0..joints.len())
            .filter(|&i| joints[i].parent.is_none())
            .collect();
        let ibm: Vec<f32> = rig
            .inverse_bind
            .iter()
            .flat_map(|m| column_major(&to_metres(m)))
            .collect();
        let ibm_bytes: Vec<u8> = ibm.iter().flat_map(|v| v.to_le_bytes()).collect();
        // No target: inverse bind matrices are not vertex data.
        let ibm_acc = b.accessor(&ibm_bytes, None, FLOAT, joints.len(), "MAT4");
        let mut skin = json!({
            "joints": (0..joints.len()).collect::<Vec<_>>(),
            "inverseBindMatrices": ibm_acc,
        });
        // `skeleton` must be a common root of all joints: only one exists with a single root.
        if let [root] = roots[..] {
            skin["skeleton"] = json!(root);
        }
        skins.push(skin);
        mesh_node["skin"] = json!(0);
        if let Some(a) = animation {
            animations.push(animation_json(&mut b, a, joints.len())?);
        }
        scene_nodes.push(nodes.len());
        scene_nodes.extend(roots);
    } else {
        scene_nodes.push(0);
    }
    nodes.push(mesh_node);

    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    let mut doc = json!({
        "asset": { "version": "2.0", "generator": "avatar" },
        "scene": 0,
        "scenes": [{ "nodes": scene_nodes }],
        "nodes": nodes,
        "meshes": [{
            "primitives": [{ "attributes": attributes, "indices": indices, "mode": TRIANGLES }]
        }],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{ "byteLength": b.bin.len() }],
    });
    if !skins.is_empty() {
        doc["skins"] = json!(skins);
    }
    if !animations.is_empty() {
        doc["animations"] = json!(animations);
    }
    let mut json_bytes = serde_json::to_vec(&doc)?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = HEADER_BYTES + 2 * CHUNK_HEADER_BYTES + json_bytes.len() + b.bin.len();
    let total32 =
        u32::try_from(total).map_err(|_| anyhow!("{total} bytes are too many for a GLB file"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(b.bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(&b.bin);
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// Reads a `.glb` file.
pub fn read(path: &Path) -> Result<Model> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}", path.display()))
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// The chunks of a GLB stream.
#[derive(Debug)]
struct Chunks<'a> {
    json: &'a [u8],
    bin: Option<&'a [u8]>,
}

/// Checks the GLB header and chunk table (the `gltf` crate panics on some bad lengths) and
/// returns the JSON and BIN chunks.
fn check_container(bytes: &[u8]) -> Result<Chunks<'_>> {
    if bytes.len() < HEADER_BYTES {
        if !bytes.is_empty() && !MAGIC.starts_with(&bytes[..bytes.len().min(4)]) {
            bail!("not a GLB file (it does not start with \"glTF\")");
        }
        bail!(
            "too short for a GLB header: {} bytes, need {HEADER_BYTES}",
            bytes.len()
        );
    }
    if &bytes[..4] != MAGIC {
        bail!("not a GLB file (it does not start with \"glTF\")");
    }
    let version = u32_at(bytes, 4).unwrap_or(0);
    if version != 2 {
        bail!("GLB version {version} is not supported (only glTF 2.0 binaries)");
    }
    let declared = u32_at(bytes, 8).unwrap_or(0) as usize;
    if declared < HEADER_BYTES + CHUNK_HEADER_BYTES {
        bail!(
            "the GLB header declares a length of {declared} bytes, too short to hold a JSON chunk"
        );
    }
    if declared > bytes.len() {
        bail!(
            "truncated: the GLB header declares {declared} bytes, but the file has {}",
            bytes.len()
        );
    }
    let mut at = HEADER_BYTES;
    let mut chunk = 0;
    let mut chunks = Chunks {
        json: &[],
        bin: None,
    };
    while at < declared {
        let (Some(len), Some(kind)) = (u32_at(bytes, at), u32_at(bytes, at + 4)) else {
            bail!("truncated: chunk {chunk} header at byte {at} runs past the end of the GLB");
        };
        let len = len as usize;
        let start = at + CHUNK_HEADER_BYTES;
        if start > declared || len > declared - start {
            bail!(
                "truncated: chunk {chunk} declares {len} bytes, but only {} remain",
                declared.saturating_sub(start)
            );
        }
        let data = &bytes[start..start + len];
        match (chunk, kind) {
            (0, CHUNK_JSON) => chunks.json = data,
            (0, _) => bail!("the first GLB chunk is not JSON (type 0x{kind:08x})"),
            (_, CHUNK_JSON) => bail!("GLB chunk {chunk} is a second JSON chunk"),
            (1, CHUNK_BIN) => chunks.bin = Some(data),
            (_, CHUNK_BIN) => bail!("GLB chunk {chunk} is a BIN chunk, but only the second may be"),
            // Unknown chunks are skipped, as the spec asks.
            _ => {}
        }
        at = start + len;
        chunk += 1;
    }
    Ok(chunks)
}

/// The bytes of each buffer, or why they are not available (reported only if something read
/// from that buffer is needed).
type Buffers<'a> = Vec<std::result::Result<&'a [u8], String>>;

fn resolve_buffers<'a>(doc: &gltf::Document, blob: Option<&'a [u8]>) -> Buffers<'a> {
    doc.buffers()
        .map(|buffer| {
            let i = buffer.index();
            match buffer.source() {
                Source::Bin => match blob {
                    None => Err(format!(
                        "buffer {i} refers to the GLB BIN chunk, but the file has none"
                    )),
                    Some(bin) => bin.get(..buffer.length()).ok_or_else(|| {
                        format!(
                            "buffer {i} declares {} bytes, but the BIN chunk holds {}",
                            buffer.length(),
                            bin.len()
                        )
                    }),
                },
                Source::Uri(uri) => {
                    let shown: String = uri.chars().take(60).collect();
                    Err(format!(
                        "buffer {i} refers to the URI {shown:?}: only data in the GLB's BIN \
                         chunk is supported (no external or data URIs)"
                    ))
                }
            }
        })
        .collect()
}

/// Checks that an accessor has an allowed type and lies inside its buffer view and buffer, so
/// that the `gltf` crate's readers neither panic nor come back short.
fn check_accessor(
    acc: &gltf::Accessor,
    what: &str,
    allowed: &[(DataType, Dimensions)],
    buffers: &Buffers,
) -> Result<()> {
    let i = acc.index();
    let (dt, dim) = (acc.data_type(), acc.dimensions());
    if !allowed.contains(&(dt, dim)) {
        let expected: Vec<String> = allowed
            .iter()
            .map(|(d, m)| format!("{d:?} {m:?}"))
            .collect();
        bail!(
            "{what}: accessor {i} holds {dt:?} {dim:?}, expected {}",
            expected.join(" or ")
        );
    }
    if acc.sparse().is_some() {
        bail!("{what}: accessor {i} is sparse, which is not supported");
    }
    let count = acc.count();
    if count == 0 {
        bail!("{what}: accessor {i} has count 0");
    }
    let Some(view) = acc.view() else {
        bail!("{what}: accessor {i} has no bufferView");
    };
    let elem = acc.size();
    let stride = view.stride().unwrap_or(elem);
    if stride < elem {
        bail!(
            "{what}: buffer view {} has a byteStride of {stride}, less than the {elem} bytes of one element",
            view.index()
        );
    }
    let end = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(elem))
        .and_then(|x| x.checked_add(acc.offset()));
    match end {
        Some(end) if end <= view.length() => {}
        _ => bail!(
            "{what}: accessor {i} ({count} elements of {elem} bytes from byte {}) runs past the \
             end of buffer view {} ({} bytes)",
            acc.offset(),
            view.index(),
            view.length()
        ),
    }
    let buffer = view.buffer();
    let data = match buffers.get(buffer.index()) {
        Some(Ok(data)) => *data,
        Some(Err(why)) => bail!("{what}: {why}"),
        None => bail!("{what}: buffer {} does not exist", buffer.index()),
    };
    match view.offset().checked_add(view.length()) {
        Some(end) if end <= data.len() => Ok(()),
        _ => bail!(
            "{what}: buffer view {} (bytes {}..+{}) runs past the end of buffer {} ({} bytes)",
            view.index(),
            view.offset(),
            view.length(),
            buffer.index(),
            data.len()
        ),
    }
}

/// Node parents, refusing nodes with two parents.
fn node_parents(doc: &gltf::Document) -> Result<Vec<Option<usize>>> {
    let mut parents = vec![None; doc.nodes().len()];
    for node in doc.nodes() {
        for child in node.children() {
            let c = child.index();
            if c == node.index() {
                bail!("node {c} is its own child");
            }
            if let Some(p) = parents[c] {
                bail!("node {c} has two parents ({p} and {})", node.index());
            }
            parents[c] = Some(node.index());
        }
    }
    Ok(parents)
}

/// A node's local transform (metres), f64.
fn local_transform(node: &gltf::Node) -> Result<Matrix4<f64>> {
    let i = node.index();
    match node.transform() {
        Transform::Matrix { matrix } => {
            let m = Matrix4::from_fn(|r, c| matrix[c][r] as f64);
            if !m.iter().all(|v| v.is_finite()) {
                bail!("node {i} has a non-finite matrix");
            }
            Ok(m)
        }
        Transform::Decomposed {
            translation: t,
            rotation: r,
            scale: s,
        } => {
            if !t.iter().chain(&r).chain(&s).all(|v| v.is_finite()) {
                bail!("node {i} has a non-finite translation, rotation or scale");
            }
            let q = Quaternion::new(r[3] as f64, r[0] as f64, r[1] as f64, r[2] as f64);
            if q.norm() < 1e-6 {
                bail!("node {i} has a zero rotation quaternion");
            }
            let rot = UnitQuaternion::from_quaternion(q).to_homogeneous();
            let tr = Matrix4::new_translation(&Vector3::new(t[0], t[1], t[2]).cast::<f64>());
            let sc = Matrix4::new_nonuniform_scaling(&Vector3::new(s[0], s[1], s[2]).cast::<f64>());
            Ok(tr * rot * sc)
        }
    }
}

/// Product of the local transforms from `node` up to (excluding) the first ancestor for which
/// `stop` holds, and that ancestor. Refuses cycles.
fn transform_up_to(
    doc: &gltf::Document,
    locals: &[Matrix4<f64>],
    parents: &[Option<usize>],
    node: usize,
    stop: impl Fn(usize) -> bool,
) -> Result<(Matrix4<f64>, Option<usize>)> {
    let mut m = locals[node];
    let mut cur = parents[node];
    let mut steps = 0;
    while let Some(c) = cur {
        if stop(c) {
            return Ok((m, Some(c)));
        }
        steps += 1;
        if steps > locals.len() {
            bail!(
                "the node hierarchy has a cycle through node {node} ({})",
                doc.nodes()
                    .nth(node)
                    .and_then(|n| n.name())
                    .unwrap_or("unnamed")
            );
        }
        m = locals[c] * m;
        cur = parents[c];
    }
    Ok((m, None))
}

/// JOINTS_0 and WEIGHTS_0 of a primitive's vertices.
type Influences = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// The triangle data of one primitive, in file units.
struct PrimitiveData {
    positions: Vec<[f32; 3]>,
    normals: Option<Vec<[f32; 3]>>,
    colors: Option<Vec<[f32; 3]>>,
    uvs: Option<Vec<[f32; 2]>>,
    triangles: Vec<[u32; 3]>,
    /// JOINTS_0 and WEIGHTS_0 when both exist.
    skin: Option<Influences>,
}

fn read_primitive(p: &gltf::Primitive, what: &str, buffers: &Buffers) -> Result<PrimitiveData> {
    use DataType::{F32, U8, U16, U32};
    use Dimensions::{Scalar, Vec2, Vec3, Vec4};
    let get = |b: gltf::Buffer| {
        buffers
            .get(b.index())
            .and_then(|r| r.as_ref().ok().copied())
    };
    let reader = p.reader(get);
    // The readers return exactly `count` items once check_accessor has passed; anything else
    // means a bug, reported rather than trusted.
    fn exact<T>(v: Option<Vec<T>>, n: usize, what: &str, attr: &str) -> Result<Vec<T>> {
        match v {
            Some(v) if v.len() == n => Ok(v),
            _ => bail!("{what}: could not read {n} {attr} values"),
        }
    }

    let Some(pos) = p.get(&Semantic::Positions) else {
        bail!("{what} has no POSITION attribute");
    };
    check_accessor(&pos, &format!("{what} POSITION"), &[(F32, Vec3)], buffers)?;
    let n = pos.count();
    let positions = exact(
        reader.read_positions().map(|r| r.collect()),
        n,
        what,
        "POSITION",
    )?;
    let count_ok = |acc: &gltf::Accessor, attr: &str| -> Result<()> {
        if acc.count() != n {
            bail!(
                "{what}: {attr} has {} values for {n} positions",
                acc.count()
            );
        }
        Ok(())
    };

    let normals = match p.get(&Semantic::Normals) {
        Some(acc) => {
            check_accessor(&acc, &format!("{what} NORMAL"), &[(F32, Vec3)], buffers)?;
            count_ok(&acc, "NORMAL")?;
            Some(exact(
                reader.read_normals().map(|r| r.collect()),
                n,
                what,
                "NORMAL",
            )?)
        }
        None => None,
    };
    let colors = match p.get(&Semantic::Colors(0)) {
        Some(acc) => {
            let allowed = [
                (U8, Vec3),
                (U16, Vec3),
                (F32, Vec3),
                (U8, Vec4),
                (U16, Vec4),
                (F32, Vec4),
            ];
            check_accessor(&acc, &format!("{what} COLOR_0"), &allowed, buffers)?;
            count_ok(&acc, "COLOR_0")?;
            let c = reader.read_colors(0).map(|c| c.into_rgb_f32().collect());
            Some(exact(c, n, what, "COLOR_0")?)
        }
        None => None,
    };
    let uvs = match p.get(&Semantic::TexCoords(0)) {
        Some(acc) => {
            let allowed = [(U8, Vec2), (U16, Vec2), (F32, Vec2)];
            check_accessor(&acc, &format!("{what} TEXCOORD_0"), &allowed, buffers)?;
            count_ok(&acc, "TEXCOORD_0")?;
            let t = reader.read_tex_coords(0).map(|t| t.into_f32().collect());
            Some(exact(t, n, what, "TEXCOORD_0")?)
        }
        None => None,
    };
    let skin = match (p.get(&Semantic::Joints(0)), p.get(&Semantic::Weights(0))) {
        (Some(ja), Some(wa)) => {
            check_accessor(
                &ja,
                &format!("{what} JOINTS_0"),
                &[(U8, Vec4), (U16, Vec4)],
                buffers,
            )?;
            count_ok(&ja, "JOINTS_0")?;
            let allowed = [(U8, Vec4), (U16, Vec4), (F32, Vec4)];
            check_accessor(&wa, &format!("{what} WEIGHTS_0"), &allowed, buffers)?;
            count_ok(&wa, "WEIGHTS_0")?;
            let j = reader.read_joints(0).map(|j| j.into_u16().collect());
            let w = reader.read_weights(0).map(|w| w.into_f32().collect());
            Some((
                exact(j, n, what, "JOINTS_0")?,
                exact(w, n, what, "WEIGHTS_0")?,
            ))
        }
        (None, None) => None,
        _ => bail!("{what} has only one of JOINTS_0 and WEIGHTS_0"),
    };
    let indices: Vec<u32> = match p.indices() {
        Some(acc) => {
            let allowed = [(U8, Scalar), (U16, Scalar), (U32, Scalar)];
            check_accessor(&acc, &format!("{what} indices"), &allowed, buffers)?;
            let i = reader.read_indices().map(|i| i.into_u32().collect());
            exact(i, acc.count(), what, "index")?
        }
        None => (0..n as u32).collect(),
    };
    if !indices.len().is_multiple_of(3) {
        bail!(
            "{what}: {} indices do not make whole triangles",
            indices.len()
        );
    }
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n) {
        bail!("{what}: index {bad} is out of range for {n} vertices");
    }
    let triangles = indices
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    Ok(PrimitiveData {
        positions,
        normals,
        colors,
        uvs,
        triangles,
        skin,
    })
}

/// Parses GLB bytes into a model (millimetres).
pub fn parse(bytes: &[u8]) -> Result<Model> {
    let chunks = check_container(bytes)?;
    let root: gltf::json::Root = gltf::json::deserialize::from_slice(chunks.json)
        .map_err(|e| anyhow!("the JSON chunk is not valid glTF JSON: {e}"))?;
    // gltf-json's validation indexes the POSITION accessor before checking it exists.
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            for (semantic, index) in &prim.attributes {
                if index.value() >= root.accessors.len() {
                    bail!(
                        "mesh {m} primitive {p}: attribute {semantic:?} refers to accessor {}, \
                         but there are {}",
                        index.value(),
                        root.accessors.len()
                    );
                }
            }
        }
    }
    let document = gltf::Document::from_json(root).map_err(|e| anyhow!("{e}"))?;
    let doc = &document;
    let buffers = resolve_buffers(doc, chunks.bin);

    // The first mesh with a triangle primitive; all its triangle primitives are concatenated.
    let Some(mesh) = doc
        .meshes()
        .find(|m| m.primitives().any(|p| p.mode() == Mode::Triangles))
    else {
        if doc.meshes().len() == 0 {
            bail!("the file has no mesh");
        }
        bail!("no mesh has a primitive in triangle mode (only points, lines or strips)");
    };
    let mut prims = Vec::new();
    for p in mesh.primitives().filter(|p| p.mode() == Mode::Triangles) {
        let what = format!("mesh {} primitive {}", mesh.index(), p.index());
        prims.push(read_primitive(&p, &what, &buffers)?);
    }

    let parents = node_parents(doc)?;
    let locals = doc
        .nodes()
        .map(|n| local_transform(&n))
        .collect::<Result<Vec<_>>>()?;
    let node = doc
        .nodes()
        .find(|n| n.mesh().is_some_and(|m| m.index() == mesh.index()));
    let skin = node.as_ref().and_then(|n| n.skin());

    // Concatenate, keeping an attribute only when every primitive has it.
    let all = |f: &dyn Fn(&PrimitiveData) -> bool| prims.iter().all(f);
    let has_normals = all(&|p| p.normals.is_some());
    let has_colors = all(&|p| p.colors.is_some());
    let has_uvs = all(&|p| p.uvs.is_some());
    let mut out = Mesh {
        normals: has_normals.then(Vec::new),
        colors: has_colors.then(Vec::new),
        uvs: has_uvs.then(Vec::new),
        ..Mesh::default()
    };
    let mut influences: Vec<([u16; 4], [f32; 4])> = Vec::new();
    for (k, p) in prims.iter().enumerate() {
        let base = u32::try_from(out.positions.len())
            .map_err(|_| anyhow!("more vertices than 32-bit indices can address"))?;
        out.triangles
            .extend(p.triangles.iter().map(|t| t.map(|i| i + base)));
        out.positions
            .extend(p.positions.iter().map(|&[x, y, z]| Point3::new(x, y, z)));
        if let (Some(dst), Some(src)) = (&mut out.normals, &p.normals) {
            dst.extend(src.iter().map(|&[x, y, z]| Vector3::new(x, y, z)));
        }
        if let (Some(dst), Some(src)) = (&mut out.colors, &p.colors) {
            dst.extend_from_slice(src);
        }
        if let (Some(dst), Some(src)) = (&mut out.uvs, &p.uvs) {
            dst.extend(src.iter().map(|&[u, v]| [u, 1.0 - v]));
        }
        if skin.is_some() {
            match &p.skin {
                Some((j, w)) => influences.extend(j.iter().copied().zip(w.iter().copied())),
                None => bail!(
                    "mesh {} primitive {k} has no JOINTS_0/WEIGHTS_0, but the mesh is skinned",
                    mesh.index()
                ),
            }
        }
    }
    if let Some(i) = out
        .positions
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        bail!(
            "vertex {i} has a non-finite position {:?}",
            out.positions[i]
        );
    }
    if let Some(colors) = &out.colors
        && let Some(i) = colors.iter().position(|c| !c.iter().all(|v| v.is_finite()))
    {
        bail!("vertex {i} has a non-finite colour");
    }
    if let Some(uvs) = &out.uvs
        && let Some(i) = uvs.iter().position(|c| !c.iter().all(|v| v.is_finite()))
    {
        bail!("vertex {i} has non-finite texture coordinates");
    }

    let rig = match skin {
        None => {
            // Unskinned: bake the node's world transform into the vertices.
            if let Some(node) = &node {
                let (world, _) = transform_up_to(doc, &locals, &parents, node.index(), |_| false)?;
                for p in &mut out.positions {
                    *p = world.transform_point(&p.cast::<f64>()).cast::<f32>();
                }
                if let Some(normals) = &mut out.normals {
                    let linear: Matrix3<f64> = world.fixed_view::<3, 3>(0, 0).into_owned();
                    let normal_matrix = linear.try_inverse().map(|m| m.transpose());
                    match normal_matrix {
                        Some(nm) => {
                            for v in normals.iter_mut() {
                                *v = (nm * v.cast::<f64>()).cast::<f32>();
                            }
                        }
                        None => out.normals = None,
                    }
                }
            }
            None
        }
        Some(skin) => Some(read_rig(
            doc,
            &skin,
            &locals,
            &parents,
            &influences,
            &buffers,
        )?),
    };

    for p in &mut out.positions {
        *p = Point3::from(p.coords * 1000.0);
    }
    if let Some(normals) = &mut out.normals {
        for v in normals.iter_mut() {
            let len = v.norm();
            if len.is_finite() && len > 0.0 {
                *v /= len;
            }
        }
    }
    let model = Model { mesh: out, rig };
    model.validate()?;
    Ok(model)
}

/// Skeleton, weights and inverse binds of a skin, reordered parents-first.
fn read_rig(
    doc: &gltf::Document,
    skin: &gltf::Skin,
    locals: &[Matrix4<f64>],
    parents: &[Option<usize>],
    influences: &[([u16; 4], [f32; 4])],
    buffers: &Buffers,
) -> Result<Rig> {
    let joint_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
    let count = joint_nodes.len();
    if count == 0 {
        bail!("skin {} has no joints", skin.index());
    }
    if count > usize::from(u16::MAX) + 1 {
        bail!(
            "skin {} has {count} joints, more than 16-bit joint indices allow",
            skin.index()
        );
    }
    let mut joint_of_node: HashMap<usize, usize> = HashMap::new();
    for (k, &n) in joint_nodes.iter().enumerate() {
        if joint_of_node.insert(n, k).is_some() {
            bail!("skin {} lists node {n} twice", skin.index());
        }
    }

    let mut joints = Vec::with_capacity(count);
    let mut used_names: HashMap<String, ()> = HashMap::new();
    for (k, &n) in joint_nodes.iter().enumerate() {
        // A joint's parent is its nearest ancestor that is a joint of this skin; the transforms
        // of any nodes in between (or above a root joint) are folded into its rest transform.
        let (m, parent_node) =
            transform_up_to(doc, locals, parents, n, |a| joint_of_node.contains_key(&a))?;
        let parent = parent_node.and_then(|p| joint_of_node.get(&p).copied());
        let node = doc.nodes().nth(n);
        let mut name = node
            .as_ref()
            .and_then(|nd| nd.name())
            .map(str::to_owned)
            .unwrap_or_else(|| format!("joint{n}"));
        if used_names.contains_key(&name) {
            name = format!("{name}#{n}");
        }
        used_names.insert(name.clone(), ());
        let rest_local = to_mm(&m);
        if !rest_local.iter().all(|v| v.is_finite()) {
            bail!("joint {k} ({name}) has a non-finite rest transform");
        }
        joints.push(Joint {
            name,
            parent,
            rest_local,
            limits: None,
        });
    }
    let (skeleton, new_index) = Skeleton::from_unordered(joints)?;

    let mut inverse_bind = vec![Matrix4::<f32>::identity(); count];
    if let Some(acc) = skin.inverse_bind_matrices() {
        let what = format!("skin {} inverseBindMatrices", skin.index());
        check_accessor(&acc, &what, &[(DataType::F32, Dimensions::Mat4)], buffers)?;
        if acc.count() < count {
            bail!("{what}: {} matrices for {count} joints", acc.count());
        }
        let get = |b: gltf::Buffer| {
            buffers
                .get(b.index())
                .and_then(|r| r.as_ref().ok().copied())
        };
        let reader = skin.reader(get);
        let Some(mats) = reader.read_inverse_bind_matrices() else {
            bail!("{what}: could not be read");
        };
        for (k, m) in mats.take(count).enumerate() {
            let m = Matrix4::from_fn(|r, c| m[c][r] as f64);
            if !m.iter().all(|v| v.is_finite()) {
                bail!("{what}: matrix {k} is not finite");
            }
            inverse_bind[new_index[k]] = to_mm(&m);
        }
    }

    let mut lists = Vec::with_capacity(influences.len());
    for (v, (j, w)) in influences.iter().enumerate() {
        let mut list = Vec::with_capacity(4);
        for s in 0..4 {
            if !w[s].is_finite() || w[s] < 0.0 {
                bail!("vertex {v} has an invalid skin weight {} (slot {s})", w[s]);
            }
            if w[s] > 0.0 {
                let joint = usize::from(j[s]);
                if joint >= count {
                    bail!(
                        "vertex {v} is weighted to joint {joint}, but the skin has {count} joints"
                    );
                }
                list.push((new_index[joint], w[s]));
            }
        }
        lists.push(list);
    }
    // Index 0 is a root after reordering: unweighted vertices follow it.
    let skin_weights = SkinWeights::from_lists(&lists, 0);
    Ok(Rig {
        skeleton,
        skin: skin_weights,
        inverse_bind,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn influences_sum_to_one_in_f64() {
        let (j, w) = vertex_influences(&[3, 1, 3, 0], &[0.1, 0.7, 0.3, 0.0]);
        assert_eq!(j, [3, 1, 0, 0]);
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        assert!((sum - 1.0).abs() < 1e-7, "{sum}");
        assert_eq!(w[2], 0.0);
        let (j, w) = vertex_influences(&[5, 6, 7, 8], &[0.0; 4]);
        assert_eq!((j, w), ([0; 4], [1.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn container_errors_are_specific() {
        let e = check_container(b"PK\x03\x04 not a glb at all").unwrap_err();
        assert!(e.to_string().contains("not a GLB"), "{e}");
        let mut h = b"glTF".to_vec();
        h.extend_from_slice(&1u32.to_le_bytes());
        h.extend_from_slice(&20u32.to_le_bytes());
        let e = check_container(&h).unwrap_err();
        assert!(e.to_string().contains("version 1"), "{e}");
    }
}
