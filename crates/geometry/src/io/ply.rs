//! PLY (Stanford polygon files).
//!
//! Written: binary little-endian, `element vertex` with float `x y z`, float `nx ny nz`
//! when the mesh has normals and uchar `red green blue` when it has colours, then
//! `element face` with `property list uchar int vertex_indices`.
//!
//! Read: ascii, binary little-endian and binary big-endian; any elements and properties
//! of any PLY scalar type (unknown ones are skipped). The `vertex` element needs
//! `x y z`; `nx ny nz` and `red green blue` are used when all three are present (integer
//! colours are divided by their type's maximum, float colours taken as they are). The
//! `face` element needs a list property `vertex_indices` (or `vertex_index`); polygons
//! are fan-triangulated. Errors name the element and the instance: `element face 12:
//! ...`.

use std::io::Write;
use std::path::Path;

use super::{check_for_writing, checked, read_bytes, unit_to_byte, write_atomically};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::Vec3;

/// Writes `mesh` to `path` as binary little-endian PLY (through a temporary file).
pub fn write_ply(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), GeometryError> {
    let path = path.as_ref();
    check_for_writing(path, mesh)?;
    if mesh.positions.len() > i32::MAX as usize {
        return Err(GeometryError::file(
            path,
            "PLY faces use int indices: more than 2^31 - 1 vertices",
        ));
    }
    write_atomically(path, |w| {
        let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment avatargen\n");
        header += &format!("element vertex {}\n", mesh.positions.len());
        header += "property float x\nproperty float y\nproperty float z\n";
        if mesh.normals.is_some() {
            header += "property float nx\nproperty float ny\nproperty float nz\n";
        }
        if mesh.colors.is_some() {
            header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
        }
        header += &format!("element face {}\n", mesh.triangles.len());
        header += "property list uchar int vertex_indices\nend_header\n";
        w.write_all(header.as_bytes())?;
        for (index, p) in mesh.positions.iter().enumerate() {
            for c in p {
                w.write_all(&c.to_le_bytes())?;
            }
            if let Some(normals) = &mesh.normals {
                for c in normals[index] {
                    w.write_all(&c.to_le_bytes())?;
                }
            }
            if let Some(colors) = &mesh.colors {
                w.write_all(&colors[index].map(unit_to_byte))?;
            }
        }
        for t in &mesh.triangles {
            w.write_all(&[3u8])?;
            for &v in t {
                // In range: checked against i32::MAX above.
                w.write_all(&(v as i32).to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// Reads an ascii or binary PLY file (see the module documentation).
pub fn read_ply(path: impl AsRef<Path>) -> Result<TriMesh, GeometryError> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    let mesh = parse_ply(&bytes).map_err(|message| GeometryError::file(path, message))?;
    checked(path, mesh)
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
    fn parse(name: &str) -> Option<Self> {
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

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Largest value of an integer type (the colour scale), 1 for floats.
    fn colour_scale(self) -> f64 {
        match self {
            Scalar::I8 => 127.0,
            Scalar::U8 => 255.0,
            Scalar::I16 => 32767.0,
            Scalar::U16 => 65535.0,
            Scalar::I32 => i32::MAX as f64,
            Scalar::U32 => u32::MAX as f64,
            Scalar::F32 | Scalar::F64 => 1.0,
        }
    }
}

#[derive(Debug, Clone)]
enum PropertyKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropertyKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first data byte.
    data_start: usize,
}

fn parse_header(bytes: &[u8]) -> Result<Header, String> {
    let mut offset = 0;
    let mut line_number = 0;
    let mut next_line = || -> Option<(usize, String)> {
        if offset >= bytes.len() {
            return None;
        }
        let end = bytes[offset..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|p| offset + p + 1)
            .unwrap_or(bytes.len());
        let line = String::from_utf8_lossy(&bytes[offset..end])
            .trim()
            .to_string();
        offset = end;
        line_number += 1;
        Some((line_number, line))
    };
    match next_line() {
        Some((_, magic)) if magic == "ply" => {}
        _ => return Err("not a PLY file (it does not start with 'ply')".to_string()),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some((number, line)) = next_line() else {
            return Err("header has no 'end_header' line".to_string());
        };
        let at = |message: String| format!("header line {number}: {message}");
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => break,
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", kind, _version] => {
                encoding = Some(match *kind {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    other => return Err(at(format!("unknown format '{other}'"))),
                });
            }
            ["element", name, count] => {
                let count = count
                    .parse()
                    .map_err(|_| at(format!("element count '{count}' is not a number")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count, item, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| at("property before any element".to_string()))?;
                let scalar = |t: &str| {
                    Scalar::parse(t).ok_or_else(|| at(format!("unknown property type '{t}'")))
                };
                element.properties.push(Property {
                    name: name.to_string(),
                    kind: PropertyKind::List {
                        count: scalar(count)?,
                        item: scalar(item)?,
                    },
                });
            }
            ["property", kind, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| at("property before any element".to_string()))?;
                let kind = Scalar::parse(kind)
                    .ok_or_else(|| at(format!("unknown property type '{kind}'")))?;
                element.properties.push(Property {
                    name: name.to_string(),
                    kind: PropertyKind::Scalar(kind),
                });
            }
            _ => return Err(at(format!("cannot parse '{line}'"))),
        }
    }
    let encoding = encoding.ok_or_else(|| "header has no 'format' line".to_string())?;
    Ok(Header {
        encoding,
        elements,
        data_start: offset,
    })
}

/// Where property values come from: binary bytes or ascii words.
trait Values {
    /// The next value of type `kind`; `None` when the data ends.
    fn next(&mut self, kind: Scalar) -> Result<Option<f64>, String>;
}

struct BinaryValues<'a> {
    data: &'a [u8],
    position: usize,
    little_endian: bool,
}

impl Values for BinaryValues<'_> {
    fn next(&mut self, kind: Scalar) -> Result<Option<f64>, String> {
        let size = kind.size();
        let Some(raw) = self.data.get(self.position..self.position + size) else {
            return Ok(None);
        };
        self.position += size;
        let mut buffer = [0u8; 8];
        buffer[..size].copy_from_slice(raw);
        if !self.little_endian {
            buffer[..size].reverse();
        }
        let b = buffer;
        Ok(Some(match kind {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(b),
        }))
    }
}

struct AsciiValues<'a, I: Iterator<Item = &'a str>> {
    words: I,
}

impl<'a, I: Iterator<Item = &'a str>> Values for AsciiValues<'a, I> {
    fn next(&mut self, kind: Scalar) -> Result<Option<f64>, String> {
        let Some(word) = self.words.next() else {
            return Ok(None);
        };
        let value: f64 = word
            .parse()
            .map_err(|_| format!("'{word}' is not a number"))?;
        if !kind.is_float() && value.fract() != 0.0 {
            return Err(format!("'{word}' is not an integer"));
        }
        Ok(Some(value))
    }
}

/// Which vertex properties the mesh needs, as positions in the element's property list.
struct VertexLayout {
    position: [usize; 3],
    normal: Option<[usize; 3]>,
    color: Option<([usize; 3], f64)>,
}

fn find_three(element: &Element, names: [&str; 3]) -> Option<[usize; 3]> {
    let find = |name: &str| {
        element
            .properties
            .iter()
            .position(|p| p.name == name && matches!(p.kind, PropertyKind::Scalar(_)))
    };
    Some([find(names[0])?, find(names[1])?, find(names[2])?])
}

fn vertex_layout(element: &Element) -> Result<VertexLayout, String> {
    let position = find_three(element, ["x", "y", "z"])
        .ok_or_else(|| "element vertex has no float properties x, y, z".to_string())?;
    let normal = find_three(element, ["nx", "ny", "nz"]);
    let color = find_three(element, ["red", "green", "blue"]).map(|indices| {
        let scale = match element.properties[indices[0]].kind {
            PropertyKind::Scalar(kind) => kind.colour_scale(),
            PropertyKind::List { .. } => 1.0,
        };
        (indices, scale)
    });
    Ok(VertexLayout {
        position,
        normal,
        color,
    })
}

/// Parses a whole PLY file; errors are messages naming the element and instance.
fn parse_ply(bytes: &[u8]) -> Result<TriMesh, String> {
    let header = parse_header(bytes)?;
    let data = &bytes[header.data_start..];
    let text;
    let mut values: Box<dyn Values> = match header.encoding {
        Encoding::Ascii => {
            text = String::from_utf8_lossy(data);
            Box::new(AsciiValues {
                words: text.split_ascii_whitespace(),
            })
        }
        Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => Box::new(BinaryValues {
            data,
            position: 0,
            little_endian: header.encoding == Encoding::BinaryLittleEndian,
        }),
    };
    let vertex_count = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .map(|e| e.count)
        .ok_or_else(|| "header has no 'element vertex'".to_string())?;
    let mut mesh = TriMesh::default();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut saw_faces = false;
    for element in &header.elements {
        match element.name.as_str() {
            "vertex" => {
                let layout = vertex_layout(element)?;
                read_vertices(
                    element,
                    &layout,
                    values.as_mut(),
                    &mut mesh.positions,
                    &mut normals,
                    &mut colors,
                )?;
                mesh.normals = layout.normal.map(|_| std::mem::take(&mut normals));
                mesh.colors = layout.color.map(|_| std::mem::take(&mut colors));
            }
            "face" => {
                saw_faces = true;
                read_faces(element, vertex_count, values.as_mut(), &mut mesh.triangles)?;
            }
            _ => skip_element(element, values.as_mut())?,
        }
    }
    if !saw_faces {
        return Err("header has no 'element face'".to_string());
    }
    Ok(mesh)
}

/// Reads one property of one instance into `row` (lists keep their items).
fn read_instance(
    element: &Element,
    instance: usize,
    values: &mut dyn Values,
    row: &mut Vec<f64>,
    list: &mut Vec<f64>,
    list_property: Option<usize>,
) -> Result<(), String> {
    let at = |message: String| format!("element {} {instance}: {message}", element.name);
    let ended = || at("the file ends early (truncated?)".to_string());
    row.clear();
    for (index, property) in element.properties.iter().enumerate() {
        match property.kind {
            PropertyKind::Scalar(kind) => {
                let value = values.next(kind).map_err(at)?.ok_or_else(ended)?;
                row.push(value);
            }
            PropertyKind::List { count, item } => {
                let n = values.next(count).map_err(at)?.ok_or_else(ended)?;
                if !(n >= 0.0 && n.fract() == 0.0 && n <= 1e6) {
                    return Err(at(format!(
                        "list '{}' has an invalid length {n}",
                        property.name
                    )));
                }
                let keep = list_property == Some(index);
                if keep {
                    list.clear();
                }
                for _ in 0..n as usize {
                    let v = values.next(item).map_err(at)?.ok_or_else(ended)?;
                    if keep {
                        list.push(v);
                    }
                }
                row.push(n);
            }
        }
    }
    Ok(())
}

fn read_vertices(
    element: &Element,
    layout: &VertexLayout,
    values: &mut dyn Values,
    positions: &mut Vec<Vec3>,
    normals: &mut Vec<Vec3>,
    colors: &mut Vec<Vec3>,
) -> Result<(), String> {
    // Capacity from the data, not the header count, which a broken file may inflate.
    let reserve = element.count.min(1 << 20);
    positions.reserve(reserve);
    let mut row = Vec::new();
    let mut unused = Vec::new();
    for instance in 0..element.count {
        read_instance(element, instance, values, &mut row, &mut unused, None)?;
        let pick = |indices: [usize; 3], what: &str| -> Result<Vec3, String> {
            let v = indices.map(|i| row[i] as f32);
            if v.iter().all(|c| c.is_finite()) {
                Ok(v)
            } else {
                Err(format!(
                    "element vertex {instance}: {what} {v:?} is not finite"
                ))
            }
        };
        positions.push(pick(layout.position, "position")?);
        if let Some(indices) = layout.normal {
            normals.push(pick(indices, "normal")?);
        }
        if let Some((indices, scale)) = layout.color {
            let c = pick(indices, "colour")?;
            colors.push(c.map(|v| (v as f64 / scale) as f32));
        }
    }
    Ok(())
}

fn read_faces(
    element: &Element,
    vertex_count: usize,
    values: &mut dyn Values,
    triangles: &mut Vec<[u32; 3]>,
) -> Result<(), String> {
    let list_property = element
        .properties
        .iter()
        .position(|p| {
            matches!(p.kind, PropertyKind::List { .. })
                && (p.name == "vertex_indices" || p.name == "vertex_index")
        })
        .ok_or_else(|| "element face has no list property 'vertex_indices'".to_string())?;
    triangles.reserve(element.count.min(1 << 20));
    let mut row = Vec::new();
    let mut polygon = Vec::new();
    for instance in 0..element.count {
        read_instance(
            element,
            instance,
            values,
            &mut row,
            &mut polygon,
            Some(list_property),
        )?;
        let at = |message: String| format!("element face {instance}: {message}");
        if polygon.len() < 3 {
            return Err(at(format!(
                "polygon has {} vertices, at least 3 needed",
                polygon.len()
            )));
        }
        let mut indices = Vec::with_capacity(polygon.len());
        for &v in &polygon {
            if !(v >= 0.0 && v.fract() == 0.0 && (v as usize) < vertex_count) {
                return Err(at(format!("vertex index {v} is outside 0..{vertex_count}")));
            }
            indices.push(v as u32);
        }
        for k in 1..indices.len() - 1 {
            triangles.push([indices[0], indices[k], indices[k + 1]]);
        }
    }
    Ok(())
}

fn skip_element(element: &Element, values: &mut dyn Values) -> Result<(), String> {
    let mut row = Vec::new();
    let mut list = Vec::new();
    for instance in 0..element.count {
        read_instance(element, instance, values, &mut row, &mut list, None)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASCII: &str = "ply\nformat ascii 1.0\ncomment test\nelement vertex 4\n\
        property float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\n\
        element face 1\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 255 255 255\n4 0 1 2 3\n";

    #[test]
    fn ascii_quad_with_colours() {
        let mesh = parse_ply(ASCII.as_bytes()).unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(mesh.colors.unwrap()[1], [0.0, 1.0, 0.0]);
        assert!(mesh.normals.is_none());
    }

    #[test]
    fn errors_name_the_element() {
        let truncated = &ASCII[..ASCII.len() - 4];
        let e = parse_ply(truncated.as_bytes()).unwrap_err();
        assert!(e.starts_with("element face 0:"), "{e}");
        let bad_index = ASCII.replace("4 0 1 2 3", "3 0 1 9");
        let e = parse_ply(bad_index.as_bytes()).unwrap_err();
        assert!(e.contains("face 0") && e.contains('9'), "{e}");
        let nan = ASCII.replace("1 1 0 0 0 255", "1 nan 0 0 0 255");
        let e = parse_ply(nan.as_bytes()).unwrap_err();
        assert!(e.starts_with("element vertex 2:"), "{e}");
        assert!(parse_ply(b"plx\n").is_err());
    }
}
