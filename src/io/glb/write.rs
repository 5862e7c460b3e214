//! Writing a model as binary glTF: the mesh in metres, the skin's joints and inverse binds,
//! and optionally an animation of the joints.

use super::*;

/// Writes `model` as a `.glb` file (atomically).
pub fn write(path: &Path, model: &Model) -> Result<()> {
    let bytes = to_bytes(model).with_context(|| format!("{}", path.display()))?;
    crate::io::atomic::write_bytes(path, &bytes)
}

/// The BIN chunk and the JSON descriptions of its views and accessors, built together so that
/// offsets and lengths cannot disagree.
#[derive(Default)]
pub(super) struct BinBuilder {
    pub(super) bin: Vec<u8>,
    pub(super) views: Vec<Value>,
    pub(super) accessors: Vec<Value>,
}

impl BinBuilder {
    /// Appends a buffer view (4-byte aligned) and returns its index.
    pub(super) fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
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
    pub(super) fn accessor(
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

pub(super) fn f32_bytes<const N: usize>(items: impl Iterator<Item = [f32; N]>) -> Vec<u8> {
    items
        .flat_map(|a| a.into_iter().flat_map(f32::to_le_bytes))
        .collect()
}

/// An f32 as the f64 with the same shortest decimal form, so that the JSON reads `0.9` rather
/// than `0.8999999761581421` and still parses back to the same f32.
pub(super) fn short(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

/// A millimetre transform as the metre transform glTF wants.
pub(super) fn to_metres(m: &Matrix4<f32>) -> Matrix4<f64> {
    let mut m = m.cast::<f64>();
    for r in 0..3 {
        m[(r, 3)] /= MM_PER_M;
    }
    m
}

/// A metre transform from the file as the millimetre transform the project uses.
pub(super) fn to_mm(m: &Matrix4<f64>) -> Matrix4<f32> {
    let mut m = *m;
    for r in 0..3 {
        m[(r, 3)] *= MM_PER_M;
    }
    m.cast::<f32>()
}

/// An affine matrix with its last row made exactly 0 0 0 1 when it is that up to rounding (the
/// validator checks it exactly), as glTF's column-major 16 numbers.
pub(super) fn column_major(m: &Matrix4<f64>) -> Vec<f32> {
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
pub(super) fn node_transform(rest_local_mm: &Matrix4<f32>, node: &mut Value) {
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
pub(super) fn vertex_influences(joints: &[u16; 4], weights: &[f32; 4]) -> ([u16; 4], [f32; 4]) {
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
pub(super) fn animation_json(
    b: &mut BinBuilder,
    a: &JointAnimation,
    joints: usize,
) -> Result<Value> {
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

pub(super) fn to_bytes_with(model: &Model, animation: Option<&JointAnimation>) -> Result<Vec<u8>> {
    check_writable(model)?;
    let mut b = BinBuilder::default();
    let mut attributes = write_mesh_attributes(&mut b, &model.mesh)?;
    if let Some(rig) = &model.rig {
        write_skin_attributes(&mut b, rig, model.mesh.vertex_count(), &mut attributes)?;
    }
    let indices = write_indices(&mut b, &model.mesh);
    if animation.is_some() && model.rig.is_none() {
        bail!("an animation needs the model's skeleton: the model has no rig");
    }
    let scene = write_scene(&mut b, model, animation)?;

    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    let mut doc = json!({
        "asset": { "version": "2.0", "generator": "avatar" },
        "scene": 0,
        "scenes": [{ "nodes": scene.scene_nodes }],
        "nodes": scene.nodes,
        "meshes": [{
            "primitives": [{ "attributes": attributes, "indices": indices, "mode": TRIANGLES }]
        }],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{ "byteLength": b.bin.len() }],
    });
    if !scene.skins.is_empty() {
        doc["skins"] = json!(scene.skins);
    }
    if !scene.animations.is_empty() {
        doc["animations"] = json!(scene.animations);
    }
    assemble_glb(&doc, &b.bin)
}

/// Refuses what glTF cannot hold before anything is written.
fn check_writable(model: &Model) -> Result<()> {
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
    Ok(())
}

/// POSITION, NORMAL, COLOR_0 and TEXCOORD_0, each as the validator accepts it.
fn write_mesh_attributes(
    b: &mut BinBuilder,
    mesh: &Mesh,
) -> Result<serde_json::Map<String, Value>> {
    let n = mesh.vertex_count();
    let mut attributes = serde_json::Map::new();
    attributes.insert("POSITION".into(), json!(write_positions(b, mesh)));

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
    Ok(attributes)
}

fn write_positions(b: &mut BinBuilder, mesh: &Mesh) -> usize {
    // note: min/max are required and must match the f32 data exactly, so they are taken from
    // the written values and printed as the f64 of those f32.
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
        mesh.vertex_count(),
        "VEC3",
    );
    b.accessors[acc]["min"] = json!(min.map(f64::from));
    b.accessors[acc]["max"] = json!(max.map(f64::from));
    acc
}

fn write_skin_attributes(
    b: &mut BinBuilder,
    rig: &Rig,
    n: usize,
    attributes: &mut serde_json::Map<String, Value>,
) -> Result<()> {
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
    Ok(())
}

fn write_indices(b: &mut BinBuilder, mesh: &Mesh) -> usize {
    let index_bytes: Vec<u8> = mesh
        .triangles
        .iter()
        .flat_map(|t| t.iter().flat_map(|i| i.to_le_bytes()))
        .collect();
    b.accessor(
        &index_bytes,
        Some(ELEMENT_ARRAY_BUFFER),
        UNSIGNED_INT,
        mesh.triangles.len() * 3,
        "SCALAR",
    )
}

/// The document's nodes (the joints, then the mesh), the scene's roots, the skin and the
/// animation.
#[derive(Default)]
struct SceneJson {
    nodes: Vec<Value>,
    scene_nodes: Vec<usize>,
    skins: Vec<Value>,
    animations: Vec<Value>,
}

fn write_scene(
    b: &mut BinBuilder,
    model: &Model,
    animation: Option<&JointAnimation>,
) -> Result<SceneJson> {
    let mut scene = SceneJson::default();
    let mut mesh_node = json!({ "name": "avatar", "mesh": 0 });
    if let Some(rig) = &model.rig {
        write_skeleton(b, rig, animation, &mut scene)?;
        mesh_node["skin"] = json!(0);
    } else {
        scene.scene_nodes.push(0);
    }
    scene.nodes.push(mesh_node);
    Ok(scene)
}

/// The joints as nodes, the skin over them with its inverse binds, and the animation; the
/// scene's roots are the mesh node (next after the joints) and the skeleton's roots.
fn write_skeleton(
    b: &mut BinBuilder,
    rig: &Rig,
    animation: Option<&JointAnimation>,
    scene: &mut SceneJson,
) -> Result<()> {
    let joints = rig.skeleton.joints();
    let children = rig.skeleton.children();
    for (i, joint) in joints.iter().enumerate() {
        let mut node = json!({ "name": joint.name });
        node_transform(&joint.rest_local, &mut node);
        if !children[i].is_empty() {
            node["children"] = json!(children[i]);
        }
        scene.nodes.push(node);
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
    scene.skins.push(skin);
    if let Some(a) = animation {
        scene.animations.push(animation_json(b, a, joints.len())?);
    }
    scene.scene_nodes.push(scene.nodes.len());
    scene.scene_nodes.extend(roots);
    Ok(())
}

/// The JSON chunk is padded with spaces, not zeros, so that it stays valid JSON; the
/// spec wants every chunk 4-byte aligned.
fn assemble_glb(doc: &Value, bin: &[u8]) -> Result<Vec<u8>> {
    let mut json_bytes = serde_json::to_vec(doc)?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = HEADER_BYTES + 2 * CHUNK_HEADER_BYTES + json_bytes.len() + bin.len();
    let total32 =
        u32::try_from(total).map_err(|_| anyhow!("{total} bytes are too many for a GLB file"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(bin);
    Ok(out)
}
