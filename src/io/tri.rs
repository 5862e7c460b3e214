//! The `.tri` model container, TRI version 10 (`/work/shared/spec/tri-format.md`), byte for byte
//! as the RGBDAcquisition loader reads and writes it with `fread`/`fwrite` of whole C structs, so
//! that tools built on that loader open what we write and we open what they write.
//!
//! Mapping to [`Model`]: bones are the skeleton's joints in skeleton order; `boneParent` is the
//! parent's index (a root names itself); `localTransformation` is `Joint::rest_local`; the inverse
//! bind matrix is `Rig::inverse_bind`; per-bone weight lists hold every vertex with a nonzero
//! weight for that joint. Matrices are stored row-major for column vectors (translation in
//! elements 3, 7, 11).
//!
//! Reading is lenient where the reference loader is (drawType and the bone centre/extent fields
//! are ignored, trailing NULs in names are dropped, texture data is skipped) and strict where a
//! wrong value would corrupt the model: magic, version, float size, every count, every index.

use crate::body::{Joint, JointLimits, Model, Rig, Skeleton, SkinWeights};
use crate::io::atomic;
use crate::io::bytes::ByteReader;
use crate::mesh::Mesh;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Matrix4, Point3, Vector3};
use std::path::Path;

/// The only `triType` this module reads and writes.
pub const TRI_VERSION: u32 = 10;
/// `sizeof(struct TRI_Header)` on x86-64 gcc.
pub const HEADER_SIZE: usize = 136;
/// `sizeof(struct TRI_Bones_Header)` on x86-64 gcc.
pub const BONE_HEADER_SIZE: usize = 312;
const MAGIC: &[u8; 5] = b"TRI3D";
/// Skin weights store joint ids as u16.
const MAX_BONES: usize = u16::MAX as usize + 1;

/// Reads a `.tri` file.
pub fn read(path: &Path) -> Result<Model> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}", path.display()))
}

/// Writes `model` to `path` atomically; the header's name field holds the file name, as the
/// reference writer stores the file it was written to.
pub fn write(path: &Path, model: &Model) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let bytes = to_bytes(model, &name).with_context(|| format!("{}", path.display()))?;
    atomic::write_bytes(path, &bytes)
}

fn push_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn push_f32(out: &mut Vec<u8>, v: f32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Row-major for column vectors: element 3 is the x translation.
fn push_matrix(out: &mut Vec<u8>, m: &Matrix4<f32>) {
    for r in 0..4 {
        for c in 0..4 {
            push_f32(out, m[(r, c)]);
        }
    }
}

fn count_u32(what: &str, n: usize) -> Result<u32> {
    u32::try_from(n)
        .map_err(|_| anyhow!("{what}: {n} does not fit the 32-bit count of a .tri file"))
}

/// Serialises `model` as TRI version 10 with `name` in the header's name field. Refuses a model
/// that does not pass [`Model::validate`].
pub fn to_bytes(model: &Model, name: &str) -> Result<Vec<u8>> {
    model
        .validate()
        .context("refusing to write an inconsistent model as .tri")?;
    let mesh = &model.mesh;
    let n = mesh.vertex_count();
    let vertex_floats = count_u32("vertex float count", n.saturating_mul(3))?;
    let normal_floats = if mesh.normals.is_some() {
        vertex_floats
    } else {
        0
    };
    let uv_floats = match mesh.uvs {
        Some(_) => count_u32("texture coordinate count", n.saturating_mul(2))?,
        None => 0,
    };
    let color_floats = if mesh.colors.is_some() {
        vertex_floats
    } else {
        0
    };
    let index_count = count_u32("index count", mesh.triangle_count().saturating_mul(3))?;
    let name_size = count_u32("name size", name.len())?;
    let joints = model.rig.as_ref().map_or(&[][..], |r| r.skeleton.joints());
    let bone_count = count_u32("bone count", joints.len())?;
    let root_bone = joints.iter().position(|j| j.parent.is_none()).unwrap_or(0) as u32;

    let payload_words = [
        vertex_floats,
        normal_floats,
        uv_floats,
        color_floats,
        index_count,
    ]
    .iter()
    .map(|&c| c as usize)
    .sum::<usize>();
    let mut out = Vec::with_capacity(HEADER_SIZE + name.len() + 4 * payload_words);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[0; 3]);
    push_u32(&mut out, TRI_VERSION);
    push_u32(&mut out, name_size);
    push_u32(&mut out, 4); // floatSize
    push_u32(&mut out, 0); // drawType: triangles
    push_u32(&mut out, vertex_floats);
    push_u32(&mut out, normal_floats);
    push_u32(&mut out, uv_floats);
    push_u32(&mut out, color_floats);
    push_u32(&mut out, index_count);
    push_u32(&mut out, bone_count);
    push_u32(&mut out, root_bone);
    // Identity, so that skinning is global(bone) * inverseBind(bone) alone.
    push_matrix(&mut out, &Matrix4::identity());
    // Texture width, height, channels, GL buffer, uploaded-to-GPU flag.
    for _ in 0..5 {
        push_u32(&mut out, 0);
    }
    debug_assert_eq!(out.len(), HEADER_SIZE);
    out.extend_from_slice(name.as_bytes());

    for p in &mesh.positions {
        p.coords.iter().for_each(|&v| push_f32(&mut out, v));
    }
    for nrm in mesh.normals.iter().flatten() {
        nrm.iter().for_each(|&v| push_f32(&mut out, v));
    }
    for uv in mesh.uvs.iter().flatten() {
        uv.iter().for_each(|&v| push_f32(&mut out, v));
    }
    for c in mesh.colors.iter().flatten() {
        c.iter().for_each(|&v| push_f32(&mut out, v));
    }
    for t in &mesh.triangles {
        t.iter().for_each(|&i| push_u32(&mut out, i));
    }

    if let Some(rig) = &model.rig {
        write_bones(&mut out, rig, n)?;
    }
    // No texture data: width * height * channels is 0.
    Ok(out)
}

/// Per joint, the (vertex, weight) pairs with a nonzero weight, vertices ascending.
fn weights_per_joint(skin: &SkinWeights, joint_count: usize) -> Vec<Vec<(u32, f32)>> {
    let mut per_joint: Vec<Vec<(u32, f32)>> = vec![Vec::new(); joint_count];
    for (v, (js, ws)) in skin.joints.iter().zip(&skin.weights).enumerate() {
        for (&j, &w) in js.iter().zip(ws) {
            if w <= 0.0 {
                continue;
            }
            let Some(list) = per_joint.get_mut(j as usize) else {
                continue;
            };
            // The same joint in two slots of one vertex: one entry with the summed weight.
            match list.last_mut() {
                Some((lv, lw)) if *lv == v as u32 => *lw += w,
                _ => list.push((v as u32, w)),
            }
        }
    }
    per_joint
}

fn write_bones(out: &mut Vec<u8>, rig: &Rig, vertex_count: usize) -> Result<()> {
    let joints = rig.skeleton.joints();
    let children = rig.skeleton.children();
    let rest_positions = rig.skeleton.rest_positions();
    let weights = weights_per_joint(&rig.skin, joints.len());
    debug_assert!(rig.skin.len() == vertex_count);
    for (b, joint) in joints.iter().enumerate() {
        let list: &[(u32, f32)] = weights.get(b).map_or(&[], |l| l.as_slice());
        let kids: &[usize] = children.get(b).map_or(&[], |c| c.as_slice());
        let start = out.len();
        push_u32(out, joint.parent.unwrap_or(b) as u32);
        push_u32(out, count_u32("bone weight count", list.len())?);
        push_u32(out, count_u32("bone name size", joint.name.len())?);
        push_matrix(out, rig.inverse_bind.get(b).unwrap_or(&Matrix4::identity()));
        push_matrix(out, &Matrix4::identity()); // finalVertexTransformation: scratch
        push_matrix(out, &joint.rest_local);
        out.extend_from_slice(&[0; 4]); // altered + padding
        let p = rest_positions
            .get(b)
            .copied()
            .unwrap_or_else(Point3::origin);
        for v in [p.x, 0.0, p.y, 0.0, p.z, 0.0] {
            push_f32(out, v); // x, dimX, y, dimY, z, dimZ
        }
        out.extend_from_slice(&[1, 0, 0, 0]); // bonePositionSet + padding
        let (min, max) = joint
            .limits
            .map_or(([0.0; 3], [0.0; 3]), |l| (l.min, l.max));
        for axis in 0..3 {
            push_f32(out, min[axis]);
            push_f32(out, 0.0); // current rotation
            push_f32(out, max[axis]);
        }
        for _ in 0..3 {
            push_f32(out, 0.0); // min/rot/max W rotation
        }
        out.push(0); // rotationSet
        out.push(u8::from(joint.limits.is_some())); // rotationLimitsSet
        out.push(0); // isEulerRotation
        out.push(0); // eulerRotationOrder
        out.extend_from_slice(&[0; 4]); // isQuaternionRotation + padding
        let child_count = count_u32("bone child count", kids.len())?;
        push_u32(out, child_count); // allocatedNumberOfBoneChildren
        push_u32(out, child_count); // numberOfBoneChildren
        out.extend_from_slice(&[0; 4]); // notUsed1, notUsed2 + padding
        push_u32(out, 0); // notUsed3
        push_u32(out, 0); // notUsed4
        debug_assert_eq!(out.len() - start, BONE_HEADER_SIZE);

        out.extend_from_slice(joint.name.as_bytes());
        list.iter().for_each(|&(_, w)| push_f32(out, w));
        list.iter().for_each(|&(v, _)| push_u32(out, v));
        kids.iter().for_each(|&c| push_u32(out, c as u32));
    }
    Ok(())
}

/// The fixed-size fields of `TRI_Header` that the reader uses.
struct Header {
    name_size: usize,
    vertex_floats: usize,
    normal_floats: usize,
    uv_floats: usize,
    color_floats: usize,
    index_count: usize,
    bone_count: usize,
    root_bone: usize,
    global_inverse: Matrix4<f32>,
    texture_bytes: usize,
}

fn read_matrix(r: &mut ByteReader, what: &str) -> Result<Matrix4<f32>> {
    let v = r.f32_vec(16, what)?;
    Ok(Matrix4::from_row_slice(&v))
}

fn read_header(r: &mut ByteReader) -> Result<Header> {
    let total = r.remaining();
    match r.bytes(5, "the magic") {
        Ok(m) if m == MAGIC => {}
        Ok(m) => bail!(
            "not a .tri file: it starts with {:?}, not \"TRI3D\"",
            String::from_utf8_lossy(m)
        ),
        Err(_) => bail!("not a .tri file: only {total} bytes, too short for the \"TRI3D\" magic"),
    }
    if total < HEADER_SIZE {
        bail!(
            "truncated .tri header: the file is {total} bytes, the header alone is {HEADER_SIZE}"
        );
    }
    r.skip(3, "header padding")?;
    let version = r.u32("triType")?;
    if version != TRI_VERSION {
        bail!("TRI version {version} found; only version {TRI_VERSION} is supported");
    }
    let name_size = r.u32("nameSize")? as usize;
    let float_size = r.u32("floatSize")?;
    if float_size != 4 {
        bail!("floatSize is {float_size}; only 4-byte floats are supported");
    }
    // drawType: the reference loader ignores it and always draws triangles; so do we.
    r.u32("drawType")?;
    let vertex_floats = r.u32("numberOfVertices")? as usize;
    let normal_floats = r.u32("numberOfNormals")? as usize;
    let uv_floats = r.u32("numberOfTextureCoords")? as usize;
    let color_floats = r.u32("numberOfColors")? as usize;
    let index_count = r.u32("numberOfIndices")? as usize;
    let bone_count = r.u32("numberOfBones")? as usize;
    let root_bone = r.u32("rootBone")? as usize;
    let global_inverse = read_matrix(r, "boneGlobalInverseTransform")?;
    let width = r.u32("textureDataWidth")? as usize;
    let height = r.u32("textureDataHeight")? as usize;
    let channels = r.u32("textureDataChannels")? as usize;
    r.u32("textureBindGLBuffer")?;
    r.u32("textureUploadedToGPU")?;
    let texture_bytes = width
        .checked_mul(height)
        .and_then(|v| v.checked_mul(channels))
        .ok_or_else(|| {
            anyhow!("texture size {width} x {height} x {channels} is impossibly large")
        })?;

    if !vertex_floats.is_multiple_of(3) {
        bail!("vertex float count {vertex_floats} is not a multiple of 3");
    }
    let vertices = vertex_floats / 3;
    if normal_floats != 0 && normal_floats != vertex_floats {
        bail!(
            "{normal_floats} normal floats for {vertex_floats} vertex floats (must be 0 or equal)"
        );
    }
    if color_floats != 0 && color_floats != vertex_floats {
        bail!(
            "{color_floats} colour floats for {vertex_floats} vertex floats (must be 0 or equal)"
        );
    }
    if uv_floats != 0 && uv_floats != vertices * 2 {
        bail!(
            "{uv_floats} texture coordinate floats for {vertices} vertices (must be 0 or {})",
            vertices * 2
        );
    }
    if !index_count.is_multiple_of(3) {
        bail!("index count {index_count} is not a multiple of 3");
    }
    if index_count == 0 && !vertex_floats.is_multiple_of(9) {
        bail!(
            "unindexed mesh (0 indices) with {vertex_floats} vertex floats: \
             not a multiple of 9, so not whole triangles"
        );
    }
    if bone_count > MAX_BONES {
        bail!("bone count {bone_count} is more than the {MAX_BONES} joints a skin can address");
    }
    if bone_count > 0 && root_bone >= bone_count {
        bail!("rootBone {root_bone} is out of range: there are {bone_count} bones");
    }
    if !global_inverse.iter().all(|v| v.is_finite()) {
        bail!("boneGlobalInverseTransform is not finite");
    }
    Ok(Header {
        name_size,
        vertex_floats,
        normal_floats,
        uv_floats,
        color_floats,
        index_count,
        bone_count,
        root_bone,
        global_inverse,
        texture_bytes,
    })
}

/// Names are stored without terminator, but some writers count one in the size.
fn name_from(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes)
        .trim_end_matches('\0')
        .to_string()
}

fn read_mesh(r: &mut ByteReader, h: &Header) -> Result<Mesh> {
    let v = r.f32_vec(h.vertex_floats, "vertices")?;
    let positions: Vec<Point3<f32>> = v
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    if let Some(i) = positions
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        let p = positions[i];
        bail!(
            "vertex {i} has a non-finite position ({}, {}, {})",
            p.x,
            p.y,
            p.z
        );
    }
    let n = positions.len();

    let normals = if h.normal_floats > 0 {
        let v = r.f32_vec(h.normal_floats, "normals")?;
        let normals: Vec<Vector3<f32>> = v
            .chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        if let Some(i) = normals
            .iter()
            .position(|v| !v.iter().all(|c| c.is_finite()))
        {
            bail!("vertex {i} has a non-finite normal");
        }
        Some(normals)
    } else {
        None
    };
    let uvs = if h.uv_floats > 0 {
        let v = r.f32_vec(h.uv_floats, "texture coordinates")?;
        let uvs: Vec<[f32; 2]> = v.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        if let Some(i) = uvs.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            bail!("vertex {i} has non-finite texture coordinates");
        }
        Some(uvs)
    } else {
        None
    };
    let colors = if h.color_floats > 0 {
        let v = r.f32_vec(h.color_floats, "colours")?;
        let colors: Vec<[f32; 3]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        if let Some(i) = colors.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            bail!("vertex {i} has a non-finite colour");
        }
        Some(colors)
    } else {
        None
    };

    let triangles = if h.index_count > 0 {
        let idx = r.u32_vec(h.index_count, "indices")?;
        if let Some(k) = idx.iter().position(|&i| i as usize >= n) {
            bail!(
                "index {k} (triangle {}) is vertex {}, but there are only {n} vertices",
                k / 3,
                idx[k]
            );
        }
        idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    } else {
        // Unindexed triangle soup: every three vertices make a triangle.
        (0..n / 3)
            .map(|t| {
                let a = (3 * t) as u32;
                [a, a + 1, a + 2]
            })
            .collect()
    };
    Ok(Mesh {
        positions,
        normals,
        colors,
        uvs,
        triangles,
    })
}

/// One bone as stored, before the hierarchy is checked and reordered.
struct StoredBone {
    joint: Joint,
    inverse_bind: Matrix4<f32>,
    weights: Vec<f32>,
    vertices: Vec<u32>,
}

fn read_bone(r: &mut ByteReader, b: usize, h: &Header, vertex_count: usize) -> Result<StoredBone> {
    let what = format!("bone {b} header");
    let mut hr = ByteReader::new(r.bytes(BONE_HEADER_SIZE, &what)?);
    let parent = hr.u32("boneParent")? as usize;
    let weight_count = hr.u32("boneWeightsNumber")? as usize;
    let name_size = hr.u32("boneNameSize")? as usize;
    let inverse_bind = read_matrix(&mut hr, "inverse bind matrix")?;
    read_matrix(&mut hr, "finalVertexTransformation")?;
    let local = read_matrix(&mut hr, "localTransformation")?;
    hr.skip(4, "altered")?;
    hr.skip(24, "bone position")?; // x, dimX, y, dimY, z, dimZ: derivable from the hierarchy
    hr.skip(4, "bonePositionSet")?;
    let rot = hr.f32_vec(12, "rotation fields")?;
    hr.u8("rotationSet")?;
    let limits_set = hr.u8("rotationLimitsSet")?;
    hr.skip(6, "rotation flags")?;
    hr.u32("allocatedNumberOfBoneChildren")?;
    let child_count = hr.u32("numberOfBoneChildren")? as usize;

    let name = name_from(r.bytes(name_size, &format!("bone {b} name"))?);
    let label = format!("bone {b} ({name})");
    let weights = r.f32_vec(weight_count, &format!("{label} weights"))?;
    let vertices = r.u32_vec(weight_count, &format!("{label} weight vertex indices"))?;
    if let Some(&v) = vertices.iter().find(|&&v| v as usize >= vertex_count) {
        bail!("{label} weights vertex {v}, but there are only {vertex_count} vertices");
    }
    let children = r.u32_vec(child_count, &format!("{label} children"))?;
    if let Some(&c) = children.iter().find(|&&c| c as usize >= h.bone_count) {
        bail!(
            "{label} lists child {c}, but there are only {} bones",
            h.bone_count
        );
    }
    if !inverse_bind.iter().all(|v| v.is_finite()) {
        bail!("{label} has a non-finite inverse bind matrix");
    }
    let limits = if limits_set != 0 {
        let get = |k: usize| rot.get(k).copied().unwrap_or(0.0);
        let l = JointLimits {
            min: [get(0), get(3), get(6)],
            max: [get(2), get(5), get(8)],
        };
        if !l.min.iter().chain(&l.max).all(|v| v.is_finite()) {
            bail!("{label} has non-finite rotation limits");
        }
        Some(l)
    } else {
        None
    };
    Ok(StoredBone {
        joint: Joint {
            name,
            // The root's parent is itself.
            parent: (parent != b).then_some(parent),
            rest_local: local,
            limits,
        },
        inverse_bind,
        weights,
        vertices,
    })
}

/// Reorders the stored bones parents-first and turns the per-bone weight lists into per-vertex
/// weights.
fn build_rig(mut bones: Vec<StoredBone>, h: &Header, vertex_count: usize) -> Result<Rig> {
    // The spec's skinning is G * global(bone) * inverseBind(bone) * v; G on the left of every
    // chain is the same as G applied to every root, which keeps the result exact for any pose.
    if h.global_inverse != Matrix4::identity() {
        for b in bones.iter_mut().filter(|b| b.joint.parent.is_none()) {
            b.joint.rest_local = h.global_inverse * b.joint.rest_local;
        }
    }
    let mut inverse_binds = Vec::with_capacity(bones.len());
    let mut weight_lists = Vec::with_capacity(bones.len());
    let mut joints = Vec::with_capacity(bones.len());
    for b in bones {
        inverse_binds.push(b.inverse_bind);
        weight_lists.push((b.weights, b.vertices));
        joints.push(b.joint);
    }
    let (skeleton, new_index) = Skeleton::from_unordered(joints).context("bone hierarchy")?;
    let mut inverse_bind = vec![Matrix4::identity(); skeleton.len()];
    for (old, m) in inverse_binds.into_iter().enumerate() {
        if let Some(slot) = new_index.get(old).and_then(|&i| inverse_bind.get_mut(i)) {
            *slot = m;
        }
    }
    let mut lists: Vec<Vec<(usize, f32)>> = vec![Vec::new(); vertex_count];
    for (old, (weights, vertices)) in weight_lists.iter().enumerate() {
        let joint = new_index.get(old).copied().unwrap_or(0);
        for (&w, &v) in weights.iter().zip(vertices) {
            if let Some(list) = lists.get_mut(v as usize) {
                list.push((joint, w));
            }
        }
    }
    // A vertex no bone claims follows the root.
    let root = new_index.get(h.root_bone).copied().unwrap_or(0);
    let skin = SkinWeights::from_lists(&lists, root);
    Ok(Rig {
        skeleton,
        skin,
        inverse_bind,
    })
}

/// Parses a TRI version 10 file. The name field is not kept.
pub fn parse(bytes: &[u8]) -> Result<Model> {
    let mut r = ByteReader::new(bytes);
    let h = read_header(&mut r)?;
    r.skip(h.name_size, "model name")?;
    let mesh = read_mesh(&mut r, &h)?;
    let n = mesh.vertex_count();

    let rig = if h.bone_count > 0 {
        let need = h.bone_count.saturating_mul(BONE_HEADER_SIZE);
        if need > r.remaining() {
            bail!(
                "bone count {} runs past the end of the file ({} bytes left, {need} needed \
                 for the bone headers alone)",
                h.bone_count,
                r.remaining()
            );
        }
        let mut bones = Vec::with_capacity(h.bone_count);
        for b in 0..h.bone_count {
            bones.push(read_bone(&mut r, b, &h, n)?);
        }
        Some(build_rig(bones, &h, n)?)
    } else {
        None
    };
    // Texture data is not kept, but a file that announces it must hold it.
    r.skip(h.texture_bytes, "texture data")?;

    let model = Model { mesh, rig };
    model.validate().context("the model read is inconsistent")?;
    Ok(model)
}
