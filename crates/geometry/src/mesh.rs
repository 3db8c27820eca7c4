//! The indexed triangle mesh every module of the crate shares.

use crate::error::GeometryError;
use crate::vec3::{self, Vec3};

/// An indexed triangle mesh with optional per-vertex normals and colours.
///
/// Invariant after [`TriMesh::new`] (or [`TriMesh::validate`]): at least one triangle,
/// every vertex finite, every index in range, no triangle with a repeated vertex or zero
/// area. `normals` and `colors`, when present, have one entry per vertex; colours are
/// linear RGB in [0, 1].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub normals: Option<Vec<Vec3>>,
    pub colors: Option<Vec<Vec3>>,
}

impl TriMesh {
    /// Builds a mesh and checks it (see the type's invariant).
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<Self, GeometryError> {
        let mesh = TriMesh {
            positions,
            triangles,
            normals: None,
            colors: None,
        };
        mesh.validate()?;
        Ok(mesh)
    }

    /// Checks the invariant, naming the first offending vertex or triangle.
    pub fn validate(&self) -> Result<(), GeometryError> {
        if self.positions.is_empty() {
            return Err(GeometryError::NoVertices);
        }
        if self.triangles.is_empty() {
            return Err(GeometryError::NoTriangles);
        }
        for (index, p) in self.positions.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(GeometryError::NonFiniteVertex { index, value: *p });
            }
        }
        let count = self.positions.len();
        for (triangle, t) in self.triangles.iter().enumerate() {
            for &vertex in t {
                if vertex as usize >= count {
                    return Err(GeometryError::IndexOutOfRange {
                        triangle,
                        vertex,
                        count,
                    });
                }
            }
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || self.triangle_area(triangle) <= 0.0 {
                return Err(GeometryError::DegenerateTriangle { triangle });
            }
        }
        for (name, attr) in [("normals", &self.normals), ("colors", &self.colors)] {
            if let Some(a) = attr {
                if a.len() != count {
                    return Err(GeometryError::Invalid(format!(
                        "mesh has {count} vertices but {} {name}",
                        a.len()
                    )));
                }
            }
        }
        Ok(())
    }

    pub fn triangle_vertices(&self, triangle: usize) -> [Vec3; 3] {
        let t = self.triangles[triangle];
        [
            self.positions[t[0] as usize],
            self.positions[t[1] as usize],
            self.positions[t[2] as usize],
        ]
    }

    pub fn triangle_area(&self, triangle: usize) -> f32 {
        let [a, b, c] = self.triangle_vertices(triangle);
        0.5 * vec3::norm(vec3::cross(vec3::sub(b, a), vec3::sub(c, a)))
    }

    /// Axis-aligned bounds (min, max) of the vertices.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        vec3::bounds(&self.positions)
    }

    /// Area-weighted vertex normals (unit length; zero for unreferenced vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut normals = vec![[0.0f32; 3]; self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = [
                self.positions[t[0] as usize],
                self.positions[t[1] as usize],
                self.positions[t[2] as usize],
            ];
            // The cross product's length is twice the area: area weighting for free.
            let n = vec3::cross(vec3::sub(b, a), vec3::sub(c, a));
            for &v in t {
                normals[v as usize] = vec3::add(normals[v as usize], n);
            }
        }
        normals.into_iter().map(vec3::normalize).collect()
    }

    /// Fills `normals` with [`TriMesh::vertex_normals`].
    pub fn compute_normals(&mut self) {
        self.normals = Some(self.vertex_normals());
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| self.triangle_area(t) as f64)
            .sum()
    }

    /// Enclosed volume by the divergence theorem (positive for outward-facing,
    /// counter-clockwise triangles of a closed mesh).
    pub fn signed_volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let a = self.positions[t[0] as usize].map(f64::from);
                let b = self.positions[t[1] as usize].map(f64::from);
                let c = self.positions[t[2] as usize].map(f64::from);
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum()
    }

    /// True when every edge is shared by exactly two triangles with opposite orientation.
    pub fn is_watertight(&self) -> bool {
        use std::collections::HashMap;
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a, b)).or_insert(0) += 1;
            }
        }
        edges
            .iter()
            .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> TriMesh {
        TriMesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn tetrahedron_volume_area_and_closure() {
        let m = tetrahedron();
        assert!((m.signed_volume() - 1.0 / 6.0).abs() < 1e-9);
        let expected_area = 1.5 + 3f64.sqrt() / 2.0;
        assert!((m.area() - expected_area).abs() < 1e-6);
        assert!(m.is_watertight());
    }

    #[test]
    fn bad_meshes_are_errors() {
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(matches!(
            TriMesh::new(p.clone(), vec![]),
            Err(GeometryError::NoTriangles)
        ));
        assert!(matches!(
            TriMesh::new(p.clone(), vec![[0, 1, 3]]),
            Err(GeometryError::IndexOutOfRange { vertex: 3, .. })
        ));
        assert!(matches!(
            TriMesh::new(p.clone(), vec![[0, 1, 1]]),
            Err(GeometryError::DegenerateTriangle { triangle: 0 })
        ));
        let collinear = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!(matches!(
            TriMesh::new(collinear, vec![[0, 1, 2]]),
            Err(GeometryError::DegenerateTriangle { .. })
        ));
        let mut nan = p;
        nan[1][2] = f32::NAN;
        assert!(matches!(
            TriMesh::new(nan, vec![[0, 1, 2]]),
            Err(GeometryError::NonFiniteVertex { index: 1, .. })
        ));
    }
}
