//! PLY meshes (the scanner's output): ASCII, binary little-endian and binary big-endian.
//!
//! Read: vertex `x y z` (any numeric type), optional `nx ny nz`, optional `red green blue`
//! (uchar as 0..255, ushort as 0..65535, float/double as 0..1; `alpha` ignored), optional texture
//! coordinates (`s t`, `u v` or `texture_u texture_v`); faces from a `vertex_indices` (or
//! `vertex_index`) list of any integer count and index type, polygons fan-triangulated. Every
//! other property and element is skipped by its declared type. A face with fewer than 3 vertices
//! is an error, not silently dropped: it means the file is not the mesh it claims to be.
//!
//! Write: `float x y z`, `float nx ny nz` when there are normals, `uchar red green blue` when
//! there are colours, faces as `list uchar int vertex_indices`; texture coordinates are not
//! written.

use crate::io::atomic;
use crate::io::bytes::ByteReader;
use crate::mesh::Mesh;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Point3, Vector3};
use std::fmt::Write as _;
use std::path::Path;

/// How [`to_bytes`] and [`write`] encode the data after the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
}

/// Reads a PLY mesh.
pub fn read(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}", path.display()))
}

/// Writes `mesh` atomically; refuses a mesh that fails [`Mesh::validate`].
pub fn write(path: &Path, mesh: &Mesh, encoding: PlyEncoding) -> Result<()> {
    mesh.validate()
        .with_context(|| format!("{}: refusing to write an invalid mesh", path.display()))?;
    if mesh.vertex_count() > i32::MAX as usize {
        bail!(
            "{}: {} vertices do not fit PLY's int face indices",
            path.display(),
            mesh.vertex_count()
        );
    }
    atomic::write_bytes(path, &to_bytes(mesh, encoding))
}

/// Serialises `mesh`. Normals and colours are written only when there is one per vertex.
pub fn to_bytes(mesh: &Mesh, encoding: PlyEncoding) -> Vec<u8> {
    let n = mesh.vertex_count();
    let normals = mesh.normals.as_ref().filter(|v| v.len() == n);
    let colors = mesh.colors.as_ref().filter(|v| v.len() == n);
    let mut h = String::from("ply\n");
    h.push_str(match encoding {
        PlyEncoding::Ascii => "format ascii 1.0\n",
        PlyEncoding::BinaryLittleEndian => "format binary_little_endian 1.0\n",
    });
    h.push_str("comment avatar: millimetres, avatar frame\n");
    let _ = writeln!(h, "element vertex {n}");
    h.push_str("property float x\nproperty float y\nproperty float z\n");
    if normals.is_some() {
        h.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if colors.is_some() {
        h.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    let _ = writeln!(h, "element face {}", mesh.triangle_count());
    h.push_str("property list uchar int vertex_indices\nend_header\n");

    let to_u8 = |c: f32| (c * 255.0).round().clamp(0.0, 255.0) as u8;
    let mut out = h.into_bytes();
    match encoding {
        PlyEncoding::Ascii => {
            let mut s = String::new();
            for (i, p) in mesh.positions.iter().enumerate() {
                // `{}` prints the shortest text that parses back to the same f32.
                let _ = write!(s, "{} {} {}", p.x, p.y, p.z);
                if let Some(v) = normals.and_then(|ns| ns.get(i)) {
                    let _ = write!(s, " {} {} {}", v.x, v.y, v.z);
                }
                if let Some(c) = colors.and_then(|cs| cs.get(i)) {
                    let _ = write!(s, " {} {} {}", to_u8(c[0]), to_u8(c[1]), to_u8(c[2]));
                }
                s.push('\n');
            }
            for t in &mesh.triangles {
                let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
            }
            out.extend_from_slice(s.as_bytes());
        }
        PlyEncoding::BinaryLittleEndian => {
            for (i, p) in mesh.positions.iter().enumerate() {
                for v in [p.x, p.y, p.z] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(v) = normals.and_then(|ns| ns.get(i)) {
                    for c in [v.x, v.y, v.z] {
                        out.extend_from_slice(&c.to_le_bytes());
                    }
                }
                if let Some(c) = colors.and_then(|cs| cs.get(i)) {
                    out.extend(c.iter().map(|&c| to_u8(c)));
                }
            }
            for t in &mesh.triangles {
                out.push(3);
                for &i in t {
                    out.extend_from_slice(&i.to_le_bytes());
                }
            }
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    Binary { big_endian: bool },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

impl Element {
    /// The fewest bytes (binary) a record can take: every list empty.
    fn min_record_bytes(&self) -> usize {
        self.properties
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { count, .. } => count.size(),
            })
            .sum()
    }
}

struct Header {
    format: Format,
    elements: Vec<Element>,
    /// Offset of the first byte after the `end_header` line.
    body_start: usize,
    /// Number of header lines, for ASCII line numbers.
    lines: usize,
}

fn parse_header(bytes: &[u8]) -> Result<Header> {
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")) {
        let head =
            String::from_utf8_lossy(bytes.get(..bytes.len().min(8)).unwrap_or(&[])).into_owned();
        bail!("not a PLY file: it starts with {head:?}, not a \"ply\" line");
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut pos = 0;
    let mut line_no = 0;
    loop {
        let Some(len) = bytes
            .get(pos..)
            .and_then(|rest| rest.iter().position(|&b| b == b'\n'))
        else {
            bail!("the PLY header has no end_header line");
        };
        let raw = bytes.get(pos..pos + len).unwrap_or(&[]);
        pos += len + 1;
        line_no += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| anyhow!("PLY header line {line_no} is not text"))?;
        let mut tok = line.split_ascii_whitespace();
        let Some(keyword) = tok.next() else { continue };
        let rest: Vec<&str> = tok.collect();
        match keyword {
            "ply" if line_no == 1 => {}
            "comment" | "obj_info" => {}
            "format" => format = Some(parse_format(&rest, line_no)?),
            "element" => elements.push(parse_element(&rest, line, line_no)?),
            "property" => {
                let Some(el) = elements.last_mut() else {
                    bail!("PLY header line {line_no}: property before any element");
                };
                el.properties.push(parse_property(&rest, line, line_no)?);
            }
            "end_header" => break,
            other => bail!("PLY header line {line_no}: unknown keyword {other:?}"),
        }
    }
    let Some(format) = format else {
        bail!("the PLY header has no format line");
    };
    Ok(Header {
        format,
        elements,
        body_start: pos,
        lines: line_no,
    })
}

fn parse_format(rest: &[&str], line_no: usize) -> Result<Format> {
    Ok(match rest.first().copied() {
        Some("ascii") => Format::Ascii,
        Some("binary_little_endian") => Format::Binary { big_endian: false },
        Some("binary_big_endian") => Format::Binary { big_endian: true },
        other => bail!(
            "PLY header line {line_no}: unknown format {:?}",
            other.unwrap_or("")
        ),
    })
}

fn parse_element(rest: &[&str], line: &str, line_no: usize) -> Result<Element> {
    let [name, count] = rest else {
        bail!("PLY header line {line_no}: expected \"element NAME COUNT\", got {line:?}");
    };
    let count = count.parse::<usize>().map_err(|_| {
        anyhow!("PLY header line {line_no}: element {name} count {count:?} is not a number")
    })?;
    Ok(Element {
        name: name.to_string(),
        count,
        properties: Vec::new(),
    })
}

/// A `property TYPE NAME` or `property list COUNT ITEM NAME` line; a list's count must be an
/// integer type, since it says how many items follow.
fn parse_property(rest: &[&str], line: &str, line_no: usize) -> Result<Property> {
    let ty = |name: &str| {
        Scalar::from_name(name)
            .ok_or_else(|| anyhow!("PLY header line {line_no}: unknown property type {name:?}"))
    };
    let (kind, name) = match rest {
        ["list", count, item, name] => (
            Kind::List {
                count: ty(count)?,
                item: ty(item)?,
            },
            name,
        ),
        [t, name] if *t != "list" => (Kind::Scalar(ty(t)?), name),
        _ => bail!("PLY header line {line_no}: malformed property line {line:?}"),
    };
    if let Kind::List { count, .. } = kind
        && !count.is_integer()
    {
        bail!("PLY header line {line_no}: list count type must be an integer");
    }
    Ok(Property {
        name: name.to_string(),
        kind,
    })
}

/// Where values come from: binary bytes or ASCII tokens.
trait Source {
    fn scalar(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64>;
    /// Fails when `count` records of at least `min_bytes` bytes (binary) or `min_tokens` tokens
    /// (ASCII) cannot be present, so that nothing is allocated from a lying count.
    fn check_room(
        &self,
        count: usize,
        min_bytes: usize,
        min_tokens: usize,
        what: &str,
    ) -> Result<()>;
}

struct BinarySource<'a> {
    r: ByteReader<'a>,
    big_endian: bool,
}

impl Source for BinarySource<'_> {
    fn scalar(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64> {
        let be = self.big_endian;
        let r = &mut self.r;
        let read = |r: &mut ByteReader| -> Result<f64> {
            Ok(match ty {
                Scalar::I8 => i8::from_le_bytes(r.array("")?) as f64,
                Scalar::U8 => r.u8("")? as f64,
                Scalar::I16 => {
                    let a = r.array("")?;
                    (if be {
                        i16::from_be_bytes(a)
                    } else {
                        i16::from_le_bytes(a)
                    }) as f64
                }
                Scalar::U16 => {
                    let a = r.array("")?;
                    (if be {
                        u16::from_be_bytes(a)
                    } else {
                        u16::from_le_bytes(a)
                    }) as f64
                }
                Scalar::I32 => {
                    let a = r.array("")?;
                    (if be {
                        i32::from_be_bytes(a)
                    } else {
                        i32::from_le_bytes(a)
                    }) as f64
                }
                Scalar::U32 => {
                    let a = r.array("")?;
                    (if be {
                        u32::from_be_bytes(a)
                    } else {
                        u32::from_le_bytes(a)
                    }) as f64
                }
                Scalar::F32 => {
                    let a = r.array("")?;
                    (if be {
                        f32::from_be_bytes(a)
                    } else {
                        f32::from_le_bytes(a)
                    }) as f64
                }
                Scalar::F64 => {
                    let a = r.array("")?;
                    if be {
                        f64::from_be_bytes(a)
                    } else {
                        f64::from_le_bytes(a)
                    }
                }
            })
        };
        let left = r.remaining();
        read(r).map_err(|_| {
            anyhow!(
                "{} runs past the end of the data ({left} bytes left)",
                what()
            )
        })
    }

    fn check_room(&self, count: usize, min_bytes: usize, _: usize, what: &str) -> Result<()> {
        let left = self.r.remaining();
        match count.checked_mul(min_bytes) {
            Some(need) if need <= left => Ok(()),
            _ => bail!(
                "{what}: count {count} runs past the end of the data ({left} bytes left, \
                 at least {min_bytes} bytes needed per item)"
            ),
        }
    }
}

struct AsciiSource<'a> {
    text: &'a [u8],
    pos: usize,
    line: usize,
    tokens_left: usize,
}

impl<'a> AsciiSource<'a> {
    fn next_token(&mut self) -> Option<&'a str> {
        while let Some(&b) = self.text.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while self
            .text
            .get(self.pos)
            .is_some_and(|b| !b.is_ascii_whitespace())
        {
            self.pos += 1;
        }
        let tok = self.text.get(start..self.pos).filter(|t| !t.is_empty())?;
        self.tokens_left = self.tokens_left.saturating_sub(1);
        std::str::from_utf8(tok).ok().or(Some("\u{fffd}"))
    }
}

impl Source for AsciiSource<'_> {
    fn scalar(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64> {
        let Some(tok) = self.next_token() else {
            bail!("{} is missing: the data ends at line {}", what(), self.line);
        };
        let value = if ty.is_integer() {
            tok.parse::<i64>()
                .ok()
                .map(|v| v as f64)
                .or_else(|| tok.parse::<f64>().ok().filter(|v| v.fract() == 0.0))
        } else {
            tok.parse::<f64>().ok()
        };
        value.ok_or_else(|| {
            anyhow!(
                "line {}: {} is {tok:?}, not {}",
                self.line,
                what(),
                if ty.is_integer() {
                    "an integer"
                } else {
                    "a number"
                }
            )
        })
    }

    fn check_room(&self, count: usize, _: usize, min_tokens: usize, what: &str) -> Result<()> {
        let left = self.tokens_left;
        match count.checked_mul(min_tokens) {
            Some(need) if need <= left => Ok(()),
            _ => bail!(
                "{what}: count {count} runs past the end of the data ({left} values left, \
                 at least {min_tokens} needed per item)"
            ),
        }
    }
}

/// Reads a list length: a non-negative integer no larger than the data that is left.
fn list_len(
    src: &mut dyn Source,
    count: Scalar,
    item: Scalar,
    what: &dyn Fn() -> String,
) -> Result<usize> {
    let n = src.scalar(count, &|| format!("{} count", what()))?;
    if !(0.0..=u32::MAX as f64).contains(&n) {
        bail!("{} has an invalid list count {n}", what());
    }
    let n = n as usize;
    src.check_room(n, item.size(), 1, &what())?;
    Ok(n)
}

fn skip_property(src: &mut dyn Source, p: &Property, what: &dyn Fn() -> String) -> Result<()> {
    match p.kind {
        Kind::Scalar(s) => {
            src.scalar(s, what)?;
        }
        Kind::List { count, item } => {
            let n = list_len(src, count, item, what)?;
            for _ in 0..n {
                src.scalar(item, what)?;
            }
        }
    }
    Ok(())
}

fn check_element_room(src: &dyn Source, el: &Element) -> Result<()> {
    src.check_room(
        el.count,
        el.min_record_bytes(),
        el.properties.len(),
        &format!("element {}", el.name),
    )
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Slot {
    X,
    Y,
    Z,
    Nx,
    Ny,
    Nz,
    R,
    G,
    B,
    U,
    V,
}

const SLOTS: usize = 11;

fn vertex_slot(name: &str) -> Option<Slot> {
    Some(match name {
        "x" => Slot::X,
        "y" => Slot::Y,
        "z" => Slot::Z,
        "nx" => Slot::Nx,
        "ny" => Slot::Ny,
        "nz" => Slot::Nz,
        "red" | "diffuse_red" => Slot::R,
        "green" | "diffuse_green" => Slot::G,
        "blue" | "diffuse_blue" => Slot::B,
        "s" | "u" | "texture_u" => Slot::U,
        "t" | "v" | "texture_v" => Slot::V,
        _ => return None,
    })
}

/// Colour values to 0..1 by their storage type.
fn colour_scale(ty: Scalar) -> f64 {
    match ty {
        Scalar::U16 | Scalar::I16 => 65535.0,
        Scalar::F32 | Scalar::F64 => 1.0,
        _ => 255.0,
    }
}

fn read_vertices(src: &mut dyn Source, el: &Element, mesh: &mut Mesh) -> Result<()> {
    // Which slot each property fills (scalars only; lists are skipped).
    let mut slot_of: Vec<Option<Slot>> = Vec::with_capacity(el.properties.len());
    let mut present = [false; SLOTS];
    let mut colour_type = [Scalar::U8; 3];
    for p in &el.properties {
        let slot = match p.kind {
            Kind::Scalar(ty) => vertex_slot(&p.name).inspect(|&s| {
                present[s as usize] = true;
                match s {
                    Slot::R => colour_type[0] = ty,
                    Slot::G => colour_type[1] = ty,
                    Slot::B => colour_type[2] = ty,
                    _ => {}
                }
            }),
            Kind::List { .. } => None,
        };
        slot_of.push(slot);
    }
    let has = |s: &[Slot]| s.iter().all(|&s| present[s as usize]);
    if !has(&[Slot::X, Slot::Y, Slot::Z]) {
        bail!("element vertex has no x, y and z properties");
    }
    let has_normals = has(&[Slot::Nx, Slot::Ny, Slot::Nz]);
    let has_colours = has(&[Slot::R, Slot::G, Slot::B]);
    let has_uvs = has(&[Slot::U, Slot::V]);
    let scale = colour_type.map(colour_scale);

    check_element_room(src, el)?;
    let n = el.count;
    let mut positions = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(if has_normals { n } else { 0 });
    let mut colours = Vec::with_capacity(if has_colours { n } else { 0 });
    let mut uvs = Vec::with_capacity(if has_uvs { n } else { 0 });
    for i in 0..n {
        let mut v = [0f64; SLOTS];
        for (p, slot) in el.properties.iter().zip(&slot_of) {
            let what = || format!("vertex {i} property {}", p.name);
            match (slot, p.kind) {
                (Some(s), Kind::Scalar(ty)) => v[*s as usize] = src.scalar(ty, &what)?,
                _ => skip_property(src, p, &what)?,
            }
        }
        let p = Point3::new(
            v[Slot::X as usize] as f32,
            v[Slot::Y as usize] as f32,
            v[Slot::Z as usize] as f32,
        );
        if !p.coords.iter().all(|c| c.is_finite()) {
            bail!(
                "vertex {i} has a non-finite position ({}, {}, {})",
                p.x,
                p.y,
                p.z
            );
        }
        positions.push(p);
        if has_normals {
            let nrm = Vector3::new(
                v[Slot::Nx as usize] as f32,
                v[Slot::Ny as usize] as f32,
                v[Slot::Nz as usize] as f32,
            );
            if !nrm.iter().all(|c| c.is_finite()) {
                bail!("vertex {i} has a non-finite normal");
            }
            normals.push(nrm);
        }
        if has_colours {
            let raw = [
                v[Slot::R as usize],
                v[Slot::G as usize],
                v[Slot::B as usize],
            ];
            if !raw.iter().all(|c| c.is_finite()) {
                bail!("vertex {i} has a non-finite colour");
            }
            let mut c = [0f32; 3];
            for k in 0..3 {
                c[k] = (raw[k] / scale[k]).clamp(0.0, 1.0) as f32;
            }
            colours.push(c);
        }
        if has_uvs {
            let uv = [v[Slot::U as usize] as f32, v[Slot::V as usize] as f32];
            if !uv.iter().all(|c| c.is_finite()) {
                bail!("vertex {i} has non-finite texture coordinates");
            }
            uvs.push(uv);
        }
    }
    mesh.positions = positions;
    mesh.normals = has_normals.then_some(normals);
    mesh.colors = has_colours.then_some(colours);
    mesh.uvs = has_uvs.then_some(uvs);
    Ok(())
}

fn read_faces(
    src: &mut dyn Source,
    el: &Element,
    vertex_count: usize,
    triangles: &mut Vec<[u32; 3]>,
) -> Result<()> {
    let Some(index_prop) = el.properties.iter().position(|p| {
        matches!(p.kind, Kind::List { .. })
            && (p.name == "vertex_indices" || p.name == "vertex_index")
    }) else {
        bail!("element face has no vertex_indices list");
    };
    check_element_room(src, el)?;
    triangles.reserve(el.count);
    let mut polygon: Vec<u32> = Vec::new();
    for f in 0..el.count {
        for (k, p) in el.properties.iter().enumerate() {
            let what = || format!("face {f} property {}", p.name);
            match p.kind {
                Kind::List { count, item } if k == index_prop => {
                    if !item.is_integer() {
                        bail!("face {f}: vertex indices must be integers, not floats");
                    }
                    let n = list_len(src, count, item, &what)?;
                    if n < 3 {
                        bail!("face {f} has {n} vertices; a face needs at least 3");
                    }
                    polygon.clear();
                    for _ in 0..n {
                        let i = src.scalar(item, &what)?;
                        if i < 0.0 || i >= vertex_count as f64 {
                            bail!(
                                "face {f} uses vertex {i}, but there are only {vertex_count} vertices"
                            );
                        }
                        polygon.push(i as u32);
                    }
                    // Fan around the first vertex; exact for the convex quads scanners write.
                    if let Some((&first, rest)) = polygon.split_first() {
                        for w in rest.windows(2) {
                            triangles.push([first, w[0], w[1]]);
                        }
                    }
                }
                _ => skip_property(src, p, &what)?,
            }
        }
    }
    Ok(())
}

fn skip_element(src: &mut dyn Source, el: &Element) -> Result<()> {
    if el.properties.is_empty() {
        return Ok(());
    }
    check_element_room(src, el)?;
    for i in 0..el.count {
        for p in &el.properties {
            skip_property(src, p, &|| format!("{} {i} property {}", el.name, p.name))?;
        }
    }
    Ok(())
}

/// Parses a PLY file in any of the three encodings.
pub fn parse(bytes: &[u8]) -> Result<Mesh> {
    let header = parse_header(bytes)?;
    if header
        .elements
        .iter()
        .filter(|e| e.name == "vertex")
        .count()
        > 1
    {
        bail!("the PLY header declares two vertex elements");
    }
    if header.elements.iter().filter(|e| e.name == "face").count() > 1 {
        bail!("the PLY header declares two face elements");
    }
    // Faces may come before vertices; the declared count bounds their indices either way.
    let vertex_count = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .map_or(0, |e| e.count);
    let body = bytes.get(header.body_start..).unwrap_or(&[]);
    let mut src: Box<dyn Source> = match header.format {
        Format::Ascii => Box::new(AsciiSource {
            text: body,
            pos: 0,
            line: header.lines + 1,
            tokens_left: body
                .split(|b| b.is_ascii_whitespace())
                .filter(|t| !t.is_empty())
                .count(),
        }),
        Format::Binary { big_endian } => Box::new(BinarySource {
            r: ByteReader::new(body),
            big_endian,
        }),
    };
    let mut mesh = Mesh::default();
    for el in &header.elements {
        match el.name.as_str() {
            "vertex" => read_vertices(src.as_mut(), el, &mut mesh)?,
            "face" => read_faces(src.as_mut(), el, vertex_count, &mut mesh.triangles)?,
            _ => skip_element(src.as_mut(), el)?,
        }
    }
    mesh.validate().context("the mesh read is inconsistent")?;
    Ok(mesh)
}
