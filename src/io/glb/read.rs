//! Reading binary glTF: the container checked chunk by chunk, accessors checked against
//! their buffers, the node tree's transforms, the primitives and the skin.

use super::*;

/// Reads a `.glb` file.
pub fn read(path: &Path) -> Result<Model> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}", path.display()))
}

pub(super) fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// The chunks of a GLB stream.
#[derive(Debug)]
pub(super) struct Chunks<'a> {
    pub(super) json: &'a [u8],
    pub(super) bin: Option<&'a [u8]>,
}

/// Checks the GLB header and chunk table (the `gltf` crate panics on some bad lengths) and
/// returns the JSON and BIN chunks.
pub(super) fn check_container(bytes: &[u8]) -> Result<Chunks<'_>> {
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
pub(super) type Buffers<'a> = Vec<std::result::Result<&'a [u8], String>>;

pub(super) fn resolve_buffers<'a>(doc: &gltf::Document, blob: Option<&'a [u8]>) -> Buffers<'a> {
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
pub(super) fn check_accessor(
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
pub(super) fn node_parents(doc: &gltf::Document) -> Result<Vec<Option<usize>>> {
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
pub(super) fn local_transform(node: &gltf::Node) -> Result<Matrix4<f64>> {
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
pub(super) fn transform_up_to(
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
pub(super) type Influences = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// The triangle data of one primitive, in file units.
pub(super) struct PrimitiveData {
    pub(super) positions: Vec<[f32; 3]>,
    pub(super) normals: Option<Vec<[f32; 3]>>,
    pub(super) colors: Option<Vec<[f32; 3]>>,
    pub(super) uvs: Option<Vec<[f32; 2]>>,
    pub(super) triangles: Vec<[u32; 3]>,
    /// JOINTS_0 and WEIGHTS_0 when both exist.
    pub(super) skin: Option<Influences>,
}

pub(super) fn read_primitive(
    p: &gltf::Primitive,
    what: &str,
    buffers: &Buffers,
) -> Result<PrimitiveData> {
    let Some(pos) = p.get(&Semantic::Positions) else {
        bail!("{what} has no POSITION attribute");
    };
    check_accessor(
        &pos,
        &format!("{what} POSITION"),
        &[(DataType::F32, Dimensions::Vec3)],
        buffers,
    )?;
    let n = pos.count();
    let src = PrimitiveSource {
        p,
        what,
        buffers,
        n,
    };
    let positions = exact(
        src.reader().read_positions().map(|r| r.collect()),
        n,
        what,
        "POSITION",
    )?;
    Ok(PrimitiveData {
        positions,
        normals: src.read_normals()?,
        colors: src.read_colors()?,
        uvs: src.read_uvs()?,
        skin: src.read_skin()?,
        triangles: src.read_triangles()?,
    })
}

/// The readers return exactly `count` items once check_accessor has passed; anything else
/// means a bug, reported rather than trusted.
fn exact<T>(v: Option<Vec<T>>, n: usize, what: &str, attr: &str) -> Result<Vec<T>> {
    match v {
        Some(v) if v.len() == n => Ok(v),
        _ => bail!("{what}: could not read {n} {attr} values"),
    }
}

fn buffer_data<'s>(buffers: &Buffers<'s>, b: gltf::Buffer) -> Option<&'s [u8]> {
    buffers
        .get(b.index())
        .and_then(|r| r.as_ref().ok().copied())
}

/// One primitive as its attributes are read: its name in messages, its buffers, and the
/// vertex count (POSITION's) every other attribute must match.
struct PrimitiveSource<'p, 'a, 's> {
    p: &'p gltf::Primitive<'a>,
    what: &'p str,
    buffers: &'p Buffers<'s>,
    n: usize,
}

impl<'p, 's> PrimitiveSource<'p, '_, 's> {
    fn reader(
        &self,
    ) -> gltf::mesh::Reader<'p, 's, impl Clone + Fn(gltf::Buffer<'p>) -> Option<&'s [u8]>> {
        let buffers = self.buffers;
        self.p.reader(move |b| buffer_data(buffers, b))
    }

    fn check(
        &self,
        acc: &gltf::Accessor,
        attr: &str,
        allowed: &[(DataType, Dimensions)],
    ) -> Result<()> {
        let (what, n) = (self.what, self.n);
        check_accessor(acc, &format!("{what} {attr}"), allowed, self.buffers)?;
        if acc.count() != n {
            bail!(
                "{what}: {attr} has {} values for {n} positions",
                acc.count()
            );
        }
        Ok(())
    }

    fn read_normals(&self) -> Result<Option<Vec<[f32; 3]>>> {
        let Some(acc) = self.p.get(&Semantic::Normals) else {
            return Ok(None);
        };
        self.check(&acc, "NORMAL", &[(DataType::F32, Dimensions::Vec3)])?;
        let v = self.reader().read_normals().map(|r| r.collect());
        Ok(Some(exact(v, self.n, self.what, "NORMAL")?))
    }

    fn read_colors(&self) -> Result<Option<Vec<[f32; 3]>>> {
        use DataType::{F32, U8, U16};
        use Dimensions::{Vec3, Vec4};
        let Some(acc) = self.p.get(&Semantic::Colors(0)) else {
            return Ok(None);
        };
        let allowed = [
            (U8, Vec3),
            (U16, Vec3),
            (F32, Vec3),
            (U8, Vec4),
            (U16, Vec4),
            (F32, Vec4),
        ];
        self.check(&acc, "COLOR_0", &allowed)?;
        let c = self
            .reader()
            .read_colors(0)
            .map(|c| c.into_rgb_f32().collect());
        Ok(Some(exact(c, self.n, self.what, "COLOR_0")?))
    }

    fn read_uvs(&self) -> Result<Option<Vec<[f32; 2]>>> {
        use DataType::{F32, U8, U16};
        let Some(acc) = self.p.get(&Semantic::TexCoords(0)) else {
            return Ok(None);
        };
        let allowed = [
            (U8, Dimensions::Vec2),
            (U16, Dimensions::Vec2),
            (F32, Dimensions::Vec2),
        ];
        self.check(&acc, "TEXCOORD_0", &allowed)?;
        let t = self
            .reader()
            .read_tex_coords(0)
            .map(|t| t.into_f32().collect());
        Ok(Some(exact(t, self.n, self.what, "TEXCOORD_0")?))
    }

    /// JOINTS_0 and WEIGHTS_0, which only make sense together.
    fn read_skin(&self) -> Result<Option<Influences>> {
        use DataType::{F32, U8, U16};
        use Dimensions::Vec4;
        let (ja, wa) = match (
            self.p.get(&Semantic::Joints(0)),
            self.p.get(&Semantic::Weights(0)),
        ) {
            (Some(ja), Some(wa)) => (ja, wa),
            (None, None) => return Ok(None),
            _ => bail!("{} has only one of JOINTS_0 and WEIGHTS_0", self.what),
        };
        self.check(&ja, "JOINTS_0", &[(U8, Vec4), (U16, Vec4)])?;
        self.check(&wa, "WEIGHTS_0", &[(U8, Vec4), (U16, Vec4), (F32, Vec4)])?;
        let reader = self.reader();
        let j = reader.read_joints(0).map(|j| j.into_u16().collect());
        let w = reader.read_weights(0).map(|w| w.into_f32().collect());
        Ok(Some((
            exact(j, self.n, self.what, "JOINTS_0")?,
            exact(w, self.n, self.what, "WEIGHTS_0")?,
        )))
    }

    /// The triangles, from the indices or, without them, from the vertices in order.
    fn read_triangles(&self) -> Result<Vec<[u32; 3]>> {
        use DataType::{U8, U16, U32};
        let (what, n) = (self.what, self.n);
        let indices: Vec<u32> = match self.p.indices() {
            Some(acc) => {
                let allowed = [
                    (U8, Dimensions::Scalar),
                    (U16, Dimensions::Scalar),
                    (U32, Dimensions::Scalar),
                ];
                check_accessor(&acc, &format!("{what} indices"), &allowed, self.buffers)?;
                let i = self.reader().read_indices().map(|i| i.into_u32().collect());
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
        Ok(indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect())
    }
}

/// Parses GLB bytes into a model (millimetres).
pub fn parse(bytes: &[u8]) -> Result<Model> {
    let chunks = check_container(bytes)?;
    let document = parse_document(chunks.json)?;
    let doc = &document;
    let buffers = resolve_buffers(doc, chunks.bin);
    let (mesh, prims) = read_triangle_mesh(doc, &buffers)?;

    let parents = node_parents(doc)?;
    let locals = doc
        .nodes()
        .map(|n| local_transform(&n))
        .collect::<Result<Vec<_>>>()?;
    let node = doc
        .nodes()
        .find(|n| n.mesh().is_some_and(|m| m.index() == mesh.index()));
    let skin = node.as_ref().and_then(|n| n.skin());

    let (mut out, influences) = concatenate_primitives(&prims, mesh.index(), skin.is_some())?;
    check_finite(&out)?;
    let rig = match skin {
        None => {
            // Unskinned: bake the node's world transform into the vertices.
            if let Some(node) = &node {
                let (world, _) = transform_up_to(doc, &locals, &parents, node.index(), |_| false)?;
                bake_transform(&world, &mut out);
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

fn parse_document(json: &[u8]) -> Result<gltf::Document> {
    let root: gltf::json::Root = gltf::json::deserialize::from_slice(json)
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
    gltf::Document::from_json(root).map_err(|e| anyhow!("{e}"))
}

/// The first mesh with a triangle primitive, and all its triangle primitives read.
fn read_triangle_mesh<'a>(
    doc: &'a gltf::Document,
    buffers: &Buffers,
) -> Result<(gltf::Mesh<'a>, Vec<PrimitiveData>)> {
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
        prims.push(read_primitive(&p, &what, buffers)?);
    }
    Ok((mesh, prims))
}

/// One vertex's JOINTS_0 and WEIGHTS_0.
type VertexInfluence = ([u16; 4], [f32; 4]);

/// The primitives as one mesh (file units), keeping an attribute only when every primitive has
/// it, and each vertex's influences when the mesh is skinned.
fn concatenate_primitives(
    prims: &[PrimitiveData],
    mesh_index: usize,
    skinned: bool,
) -> Result<(Mesh, Vec<VertexInfluence>)> {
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
    let mut influences: Vec<VertexInfluence> = Vec::new();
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
        if skinned {
            match &p.skin {
                Some((j, w)) => influences.extend(j.iter().copied().zip(w.iter().copied())),
                None => bail!(
                    "mesh {mesh_index} primitive {k} has no JOINTS_0/WEIGHTS_0, but the mesh is \
                     skinned"
                ),
            }
        }
    }
    Ok((out, influences))
}

fn check_finite(out: &Mesh) -> Result<()> {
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
    Ok(())
}

/// Moves an unskinned mesh by its node's world transform; normals go through the inverse
/// transpose, and are dropped when the transform is singular.
fn bake_transform(world: &Matrix4<f64>, out: &mut Mesh) {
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

/// Skeleton, weights and inverse binds of a skin, reordered parents-first.
pub(super) fn read_rig(
    doc: &gltf::Document,
    skin: &gltf::Skin,
    locals: &[Matrix4<f64>],
    parents: &[Option<usize>],
    influences: &[([u16; 4], [f32; 4])],
    buffers: &Buffers,
) -> Result<Rig> {
    let (joint_nodes, joint_of_node) = index_skin_joints(skin)?;
    let count = joint_nodes.len();
    let joints = read_joints(doc, locals, parents, &joint_nodes, &joint_of_node)?;
    let (skeleton, new_index) = Skeleton::from_unordered(joints)?;
    let inverse_bind = read_inverse_binds(skin, count, &new_index, buffers)?;
    let lists = weight_lists(influences, count, &new_index)?;
    // Index 0 is a root after reordering: unweighted vertices follow it.
    let skin_weights = SkinWeights::from_lists(&lists, 0);
    Ok(Rig {
        skeleton,
        skin: skin_weights,
        inverse_bind,
    })
}

/// The skin's joint nodes in its order, and each one's joint index.
fn index_skin_joints(skin: &gltf::Skin) -> Result<(Vec<usize>, HashMap<usize, usize>)> {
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
    Ok((joint_nodes, joint_of_node))
}

/// The joints in the skin's order, each named uniquely, with its parent joint and its rest
/// transform (mm) relative to that parent.
fn read_joints(
    doc: &gltf::Document,
    locals: &[Matrix4<f64>],
    parents: &[Option<usize>],
    joint_nodes: &[usize],
    joint_of_node: &HashMap<usize, usize>,
) -> Result<Vec<Joint>> {
    let mut joints = Vec::with_capacity(joint_nodes.len());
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
    Ok(joints)
}

/// The inverse bind matrices (mm) by reordered joint; the identity for a skin that gives none.
fn read_inverse_binds(
    skin: &gltf::Skin,
    count: usize,
    new_index: &[usize],
    buffers: &Buffers,
) -> Result<Vec<Matrix4<f32>>> {
    let mut inverse_bind = vec![Matrix4::<f32>::identity(); count];
    let Some(acc) = skin.inverse_bind_matrices() else {
        return Ok(inverse_bind);
    };
    let what = format!("skin {} inverseBindMatrices", skin.index());
    check_accessor(&acc, &what, &[(DataType::F32, Dimensions::Mat4)], buffers)?;
    if acc.count() < count {
        bail!("{what}: {} matrices for {count} joints", acc.count());
    }
    let reader = skin.reader(|b| buffer_data(buffers, b));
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
    Ok(inverse_bind)
}

/// Each vertex's weighted joints (reordered), refusing weights that are negative or not finite
/// and joints the skin does not have.
fn weight_lists(
    influences: &[([u16; 4], [f32; 4])],
    count: usize,
    new_index: &[usize],
) -> Result<Vec<Vec<(usize, f32)>>> {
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
    Ok(lists)
}
