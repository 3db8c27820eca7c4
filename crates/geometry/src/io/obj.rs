//! Wavefront OBJ.
//!
//! Written: `v x y z [r g b]` (colours as the common `v` extension, floats in [0, 1]),
//! `vn` when the mesh has normals, and one `f a//a b//b c//c` (or `f a b c`) per
//! triangle, 1-based. Floats are written in Rust's shortest round-trip form, so a write
//! followed by a read gives the same `f32` values.
//!
//! Read: `v` with 3 (position), 4 (position and the ignored rational weight), 6 or 7
//! (position, RGB and an ignored alpha) numbers; `vn`; `f` with any number of corners
//! `v`, `v/vt`, `v//vn` or `v/vt/vn`, fan-triangulated, with negative indices counting
//! back from the last element defined. `vt`, groups, objects, materials, smoothing
//! groups, lines and points are accepted and ignored. Since [`TriMesh`] has one normal
//! per vertex, a vertex whose corners name different `vn` gets their normalised sum;
//! vertices that no face gives a normal get the area-weighted mesh normal. Either every
//! `v` has a colour or none has.

use std::io::Write;
use std::path::Path;

use super::{check_for_writing, checked, read_bytes, write_atomically};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// Writes `mesh` to `path` as OBJ (through a temporary file renamed into place).
pub fn write_obj(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), GeometryError> {
    let path = path.as_ref();
    check_for_writing(path, mesh)?;
    write_atomically(path, |w| {
        writeln!(
            w,
            "# avatargen mesh: {} vertices, {} triangles",
            mesh.positions.len(),
            mesh.triangles.len()
        )?;
        for (index, p) in mesh.positions.iter().enumerate() {
            match &mesh.colors {
                Some(colors) => {
                    let c = colors[index];
                    writeln!(w, "v {} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2])?;
                }
                None => writeln!(w, "v {} {} {}", p[0], p[1], p[2])?,
            }
        }
        if let Some(normals) = &mesh.normals {
            for n in normals {
                writeln!(w, "vn {} {} {}", n[0], n[1], n[2])?;
            }
        }
        let with_normals = mesh.normals.is_some();
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|v| v as u64 + 1);
            if with_normals {
                writeln!(w, "f {a}//{a} {b}//{b} {c}//{c}")?;
            } else {
                writeln!(w, "f {a} {b} {c}")?;
            }
        }
        Ok(())
    })
}

/// Reads an OBJ file (see the module documentation for what is understood).
pub fn read_obj(path: impl AsRef<Path>) -> Result<TriMesh, GeometryError> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    // Names in comments and material statements may be in any encoding; the numbers
    // this reader needs are ASCII.
    let text = String::from_utf8_lossy(&bytes);
    parse_obj(&text)
        .map_err(|message| GeometryError::file(path, message))
        .and_then(|mesh| checked(path, mesh))
}

/// A face corner after index resolution: 0-based vertex and optional normal.
#[derive(Debug, Clone, Copy)]
struct Corner {
    vertex: i64,
    normal: Option<i64>,
}

/// Parses OBJ text; errors are `"line N: ..."` messages.
fn parse_obj(text: &str) -> Result<TriMesh, String> {
    let mut positions: Vec<Vec3> = Vec::new();
    let mut colors: Vec<Vec3> = Vec::new();
    let mut has_colors: Option<bool> = None;
    let mut file_normals: Vec<Vec3> = Vec::new();
    // Triangles with the line they came from, checked once every vertex is known.
    let mut faces: Vec<([Corner; 3], usize)> = Vec::new();
    for (line_index, raw_line) in text.lines().enumerate() {
        let line_number = line_index + 1;
        let at = |message: String| format!("line {line_number}: {message}");
        let line = raw_line.split('#').next().unwrap_or("").trim();
        let mut words = line.split_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        match keyword {
            "v" => {
                let numbers = parse_numbers(words).map_err(at)?;
                let colored = match numbers.len() {
                    3 | 4 => false,
                    6 | 7 => true,
                    n => {
                        return Err(at(format!(
                            "vertex has {n} numbers; expected x y z [w] or x y z r g b [a]"
                        )))
                    }
                };
                match has_colors {
                    None => has_colors = Some(colored),
                    Some(previous) if previous != colored => {
                        return Err(at(format!(
                            "vertex {} {} a colour but earlier vertices {}",
                            positions.len() + 1,
                            if colored { "has" } else { "has no" },
                            if previous { "have one" } else { "do not" }
                        )))
                    }
                    Some(_) => {}
                }
                positions.push([numbers[0], numbers[1], numbers[2]]);
                if colored {
                    colors.push([numbers[3], numbers[4], numbers[5]]);
                }
            }
            "vn" => {
                let numbers = parse_numbers(words).map_err(at)?;
                if numbers.len() != 3 {
                    return Err(at(format!(
                        "normal has {} numbers, expected 3",
                        numbers.len()
                    )));
                }
                file_normals.push([numbers[0], numbers[1], numbers[2]]);
            }
            "f" => {
                let corners = words
                    .map(|word| parse_corner(word, positions.len(), file_normals.len()))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(at)?;
                if corners.len() < 3 {
                    return Err(at(format!(
                        "face has {} corners, at least 3 needed",
                        corners.len()
                    )));
                }
                for k in 1..corners.len() - 1 {
                    faces.push(([corners[0], corners[k], corners[k + 1]], line_number));
                }
            }
            _ => {}
        }
    }
    build_mesh(positions, colors, has_colors, file_normals, faces)
}

fn parse_numbers<'a>(words: impl Iterator<Item = &'a str>) -> Result<Vec<f32>, String> {
    words
        .map(|word| match word.parse::<f32>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(format!("'{word}' is not a finite number")),
            Err(_) => Err(format!("'{word}' is not a number")),
        })
        .collect()
}

/// Parses `v`, `v/vt`, `v//vn` or `v/vt/vn` into 0-based indices; negative indices count
/// back from the `vertex_count` / `normal_count` elements defined so far.
fn parse_corner(word: &str, vertex_count: usize, normal_count: usize) -> Result<Corner, String> {
    let mut parts = word.split('/');
    let vertex_text = parts.next().unwrap_or("");
    let vertex = resolve_index(vertex_text, vertex_count, "vertex", word)?;
    let _texture = parts.next();
    let normal = match parts.next() {
        Some(text) if !text.is_empty() => Some(resolve_index(text, normal_count, "normal", word)?),
        _ => None,
    };
    if parts.next().is_some() {
        return Err(format!("face corner '{word}' has more than three parts"));
    }
    Ok(Corner { vertex, normal })
}

fn resolve_index(text: &str, defined: usize, what: &str, word: &str) -> Result<i64, String> {
    let index: i64 = text
        .parse()
        .map_err(|_| format!("face corner '{word}': {what} index '{text}' is not an integer"))?;
    match index {
        0 => Err(format!(
            "face corner '{word}': {what} index 0 (OBJ indices start at 1)"
        )),
        i if i > 0 => Ok(i - 1),
        i => {
            let resolved = defined as i64 + i;
            if resolved < 0 {
                Err(format!(
                    "face corner '{word}': relative {what} index {i} but only {defined} defined so far"
                ))
            } else {
                Ok(resolved)
            }
        }
    }
}

fn build_mesh(
    positions: Vec<Vec3>,
    colors: Vec<Vec3>,
    has_colors: Option<bool>,
    file_normals: Vec<Vec3>,
    faces: Vec<([Corner; 3], usize)>,
) -> Result<TriMesh, String> {
    let mut triangles = Vec::with_capacity(faces.len());
    let mut normal_sums = vec![[0.0f32; 3]; positions.len()];
    let mut any_normal = false;
    for (corners, line) in &faces {
        let mut triangle = [0u32; 3];
        for (slot, corner) in triangle.iter_mut().zip(corners) {
            if corner.vertex as usize >= positions.len() {
                return Err(format!(
                    "line {line}: face refers to vertex {} but the file has {} vertices",
                    corner.vertex + 1,
                    positions.len()
                ));
            }
            *slot = u32::try_from(corner.vertex)
                .map_err(|_| format!("line {line}: vertex index too large"))?;
            if let Some(n) = corner.normal {
                if n as usize >= file_normals.len() {
                    return Err(format!(
                        "line {line}: face refers to normal {} but the file has {} normals",
                        n + 1,
                        file_normals.len()
                    ));
                }
                let v = corner.vertex as usize;
                normal_sums[v] =
                    vec3::add(normal_sums[v], vec3::normalize(file_normals[n as usize]));
                any_normal = true;
            }
        }
        triangles.push(triangle);
    }
    let mut mesh = TriMesh {
        positions,
        triangles,
        normals: None,
        colors: (has_colors == Some(true)).then_some(colors),
    };
    if any_normal {
        let fallback = mesh.vertex_normals();
        let normals = normal_sums
            .into_iter()
            .zip(fallback)
            .map(|(sum, f)| {
                if vec3::norm_squared(sum) > 0.0 {
                    vec3::normalize(sum)
                } else {
                    f
                }
            })
            .collect();
        mesh.normals = Some(normals);
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quad_with_negative_indices_is_two_triangles() {
        let mesh = parse_obj("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf -4 -3 -2 -1\n").unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert!(mesh.normals.is_none() && mesh.colors.is_none());
    }

    #[test]
    fn corners_with_texture_and_normal() {
        let text =
            "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nvt 0 0\nvn 0 0 2\nf 1/1/1 2/1/1 3//1\n";
        let mesh = parse_obj(text).unwrap();
        assert_eq!(mesh.normals.unwrap()[1], [0.0, 0.0, 1.0]);
        assert_eq!(mesh.colors.unwrap()[2], [0.0, 0.0, 1.0]);
    }

    #[test]
    fn bad_lines_are_named() {
        let e = parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap_err();
        assert!(e.starts_with("line 4:"), "{e}");
        let e = parse_obj("v 0 0 nan\n").unwrap_err();
        assert!(e.starts_with("line 1:") && e.contains("finite"), "{e}");
        let e = parse_obj("v 0 0 0\nf 1 0 1\n").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
        let e = parse_obj("v 0 0 0 1 1 1\nv 0 0 0\n").unwrap_err();
        assert!(e.starts_with("line 2:"), "{e}");
    }
}
