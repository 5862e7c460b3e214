//! Wavefront OBJ meshes, through `tobj`.
//!
//! OBJ has no unit: the file holds whatever its writer used. This project writes millimetres
//! and reads coordinates as they are (a MakeHuman mesh in decimetres stays in decimetres until
//! the caller scales it). Texture coordinates keep OBJ's convention (origin bottom-left, v up),
//! which is also the in-memory one. Materials are ignored; a missing `.mtl` is not an error.
//!
//! Before `tobj` sees the text, a light pass checks every face index against the elements
//! defined so far and every number for finiteness, so that bad files give a message with a line
//! number (and `tobj` never meets an index whose arithmetic could overflow).

use crate::mesh::Mesh;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Point3, Vector3};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::Path;

/// One `g`/`o` group of an OBJ file, as its own mesh (vertices renumbered from 0).
#[derive(Debug, Clone, PartialEq)]
pub struct ObjGroup {
    pub name: String,
    pub mesh: Mesh,
}

/// Reads all groups of an OBJ file.
pub fn read_groups(path: &Path) -> Result<Vec<ObjGroup>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_groups(&bytes).with_context(|| format!("{}", path.display()))
}

/// Reads an OBJ file as one mesh (groups merged, vertices shared between them kept shared).
pub fn read(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}", path.display()))
}

/// Parses OBJ text as one mesh. Group and object lines are dropped before loading, so that a
/// vertex used by faces of several groups stays one vertex.
pub fn parse(text: &[u8]) -> Result<Mesh> {
    let text = String::from_utf8_lossy(text);
    let flat: String = text
        .lines()
        .map(|l| match l.split_whitespace().next() {
            Some("g") | Some("o") => "",
            _ => l,
        })
        .fold(String::with_capacity(text.len()), |mut s, l| {
            s.push_str(l);
            s.push('\n');
            s
        });
    let groups = parse_groups(flat.as_bytes())?;
    Ok(merge(groups.into_iter().map(|g| g.mesh)))
}

/// Parses OBJ text into its groups, in the order they first appear. Groups of the same name
/// (an OBJ may reopen a group) are merged; `default` names faces before any `g`/`o` line.
pub fn parse_groups(text: &[u8]) -> Result<Vec<ObjGroup>> {
    let text = String::from_utf8_lossy(text);
    let counts = precheck(&text)?;
    if counts.vertices == 0 {
        bail!("no vertices");
    }
    if counts.faces == 0 {
        bail!(
            "no faces: {} vertices but no polygon to make triangles from (points and lines are \
             ignored)",
            counts.vertices
        );
    }
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, _materials) = tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| anyhow!("OBJ: {e}"))?;

    let mut groups: Vec<ObjGroup> = Vec::new();
    for model in models {
        if model.mesh.positions.is_empty() {
            continue;
        }
        let name = if model.name.is_empty() {
            "default".to_owned()
        } else {
            model.name.clone()
        };
        let mesh = convert(&model.mesh).with_context(|| format!("group {name}"))?;
        match groups.iter_mut().find(|g| g.name == name) {
            Some(g) => g.mesh = merge([std::mem::take(&mut g.mesh), mesh]),
            None => groups.push(ObjGroup { name, mesh }),
        }
    }
    if groups.is_empty() {
        bail!("no vertices: no face uses a vertex");
    }
    Ok(groups)
}

/// Mean of the distinct vertex positions of the group called `name` (OBJ loaders duplicate a
/// corner once per texture coordinate, which would bias a plain mean). For MakeHuman's
/// `joint-*` cubes this is the joint position.
pub fn group_centroid(groups: &[ObjGroup], name: &str) -> Option<Point3<f32>> {
    let group = groups.iter().find(|g| g.name == name)?;
    let mut seen = HashSet::new();
    let mut sum = Vector3::<f64>::zeros();
    for p in &group.mesh.positions {
        if seen.insert([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]) {
            sum += p.coords.cast::<f64>();
        }
    }
    if seen.is_empty() {
        return None;
    }
    Some(Point3::from(sum / seen.len() as f64).cast::<f32>())
}

/// OBJ text of a mesh (millimetres): `v x y z [r g b]`, `vn`, `vt`, then `f` with the index
/// form the attributes call for. Floats are printed shortest-exact, so a round trip is lossless.
pub fn to_string(mesh: &Mesh) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# written by avatar; units: millimetres");
    let _ = writeln!(
        s,
        "# {} vertices, {} triangles",
        mesh.vertex_count(),
        mesh.triangle_count()
    );
    for (i, p) in mesh.positions.iter().enumerate() {
        match mesh.colors.as_ref().and_then(|c| c.get(i)) {
            Some([r, g, b]) => {
                let _ = writeln!(s, "v {} {} {} {r} {g} {b}", p.x, p.y, p.z);
            }
            None => {
                let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
            }
        }
    }
    if let Some(normals) = &mesh.normals {
        for n in normals {
            let _ = writeln!(s, "vn {} {} {}", n.x, n.y, n.z);
        }
    }
    if let Some(uvs) = &mesh.uvs {
        for [u, v] in uvs {
            let _ = writeln!(s, "vt {u} {v}");
        }
    }
    let (has_vt, has_vn) = (mesh.uvs.is_some(), mesh.normals.is_some());
    for t in &mesh.triangles {
        s.push('f');
        for &i in t {
            let k = u64::from(i) + 1;
            let _ = match (has_vt, has_vn) {
                (false, false) => write!(s, " {k}"),
                (true, false) => write!(s, " {k}/{k}"),
                (false, true) => write!(s, " {k}//{k}"),
                (true, true) => write!(s, " {k}/{k}/{k}"),
            };
        }
        s.push('\n');
    }
    s
}

/// Writes `mesh` as an OBJ file (millimetres), atomically.
pub fn write(path: &Path, mesh: &Mesh) -> Result<()> {
    mesh.validate()
        .with_context(|| format!("{}: cannot write an invalid mesh", path.display()))?;
    if let Some(colors) = &mesh.colors
        && colors.iter().any(|c| !c.iter().all(|v| v.is_finite()))
    {
        bail!("{}: cannot write a non-finite colour", path.display());
    }
    if let Some(uvs) = &mesh.uvs
        && uvs.iter().any(|c| !c.iter().all(|v| v.is_finite()))
    {
        bail!(
            "{}: cannot write non-finite texture coordinates",
            path.display()
        );
    }
    crate::io::atomic::write_bytes(path, to_string(mesh).as_bytes())
}

/// What the check pass counted.
#[derive(Debug)]
struct Counts {
    vertices: usize,
    faces: usize,
}

/// Checks numbers and face indices line by line; see the module comment.
fn precheck(text: &str) -> Result<Counts> {
    let (mut nv, mut nvt, mut nvn, mut nf) = (0usize, 0usize, 0usize, 0usize);
    for (line_no, line) in text.lines().enumerate() {
        let line_no = line_no + 1;
        let mut words = line.split_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        let numbers = |min: usize, what: &str, words: std::str::SplitWhitespace| -> Result<()> {
            let mut k = 0;
            for w in words {
                let x: f32 = w
                    .parse()
                    .map_err(|_| anyhow!("line {line_no}: {what} value {w:?} is not a number"))?;
                if !x.is_finite() {
                    bail!("line {line_no}: {what} has a non-finite value {w}");
                }
                k += 1;
            }
            if k < min {
                bail!("line {line_no}: {what} needs {min} numbers, found {k}");
            }
            Ok(())
        };
        match keyword {
            "v" => {
                numbers(3, "vertex", words)?;
                nv += 1;
            }
            "vt" => {
                // Some writers add a third (w) coordinate: allowed, checked, ignored.
                numbers(2, "texture coordinate", words)?;
                nvt += 1;
            }
            "vn" => {
                numbers(3, "normal", words)?;
                nvn += 1;
            }
            "f" | "l" => {
                let mut corners = 0;
                for w in words {
                    let mut parts = w.split('/');
                    for (slot, (kind, defined)) in
                        [("vertex", nv), ("texture coordinate", nvt), ("normal", nvn)]
                            .into_iter()
                            .enumerate()
                    {
                        let Some(part) = parts.next() else { break };
                        if part.is_empty() {
                            if slot == 0 {
                                bail!("line {line_no}: face corner {w:?} has no vertex index");
                            }
                            continue;
                        }
                        let i: i64 = part.parse().map_err(|_| {
                            anyhow!("line {line_no}: face index {part:?} is not an integer")
                        })?;
                        // Negative indices count back from the last element defined.
                        if i == 0 || i.unsigned_abs() > defined as u64 {
                            bail!(
                                "line {line_no}: face refers to {kind} {i}, but {defined} are \
                                 defined before it (OBJ indices start at 1)"
                            );
                        }
                    }
                    if parts.next().is_some() {
                        bail!("line {line_no}: face corner {w:?} has more than three indices");
                    }
                    corners += 1;
                }
                if keyword == "f" && corners >= 3 {
                    nf += 1;
                }
            }
            _ => {}
        }
    }
    Ok(Counts {
        vertices: nv,
        faces: nf,
    })
}

/// One `tobj` model as a mesh; attributes that not every vertex has are dropped.
fn convert(m: &tobj::Mesh) -> Result<Mesh> {
    let n = m.positions.len() / 3;
    let positions: Vec<Point3<f32>> = m
        .positions
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect();
    let normals = (m.normals.len() == 3 * n).then(|| {
        m.normals
            .chunks_exact(3)
            .map(|c| {
                let v = Vector3::new(c[0], c[1], c[2]);
                let len = v.norm();
                if len > 0.0 { v / len } else { v }
            })
            .collect()
    });
    let colors = (m.vertex_color.len() == 3 * n).then(|| {
        m.vertex_color
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect()
    });
    let uvs = (m.texcoords.len() == 2 * n)
        .then(|| m.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]).collect());
    if !m.indices.len().is_multiple_of(3) {
        bail!(
            "{} indices after triangulation do not make whole triangles",
            m.indices.len()
        );
    }
    let triangles = m
        .indices
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let mesh = Mesh {
        positions,
        normals,
        colors,
        uvs,
        triangles,
    };
    mesh.validate()?;
    Ok(mesh)
}

/// Concatenates meshes, keeping an attribute only when every part has it.
fn merge(parts: impl IntoIterator<Item = Mesh>) -> Mesh {
    let parts: Vec<Mesh> = parts.into_iter().collect();
    let every = |f: fn(&Mesh) -> bool| parts.iter().all(f);
    let mut out = Mesh {
        normals: every(|m| m.normals.is_some()).then(Vec::new),
        colors: every(|m| m.colors.is_some()).then(Vec::new),
        uvs: every(|m| m.uvs.is_some()).then(Vec::new),
        ..Mesh::default()
    };
    for m in parts {
        let base = out.positions.len() as u32;
        out.triangles
            .extend(m.triangles.iter().map(|t| t.map(|i| i + base)));
        out.positions.extend(m.positions);
        if let (Some(dst), Some(src)) = (&mut out.normals, m.normals) {
            dst.extend(src);
        }
        if let (Some(dst), Some(src)) = (&mut out.colors, m.colors) {
            dst.extend(src);
        }
        if let (Some(dst), Some(src)) = (&mut out.uvs, m.uvs) {
            dst.extend(src);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precheck_counts_and_rejects_relative_index_out_of_range() {
        let c = precheck("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -1\n").unwrap();
        assert_eq!((c.vertices, c.faces), (3, 1));
        let e = precheck("v 0 0 0\nvt 0 0\nf 1/-5 1/1 1/1\n").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        assert!(e.to_string().contains("texture coordinate -5"), "{e}");
    }
}
