//! Connectivity of a triangle mesh: the triangle across each edge and the triangles around
//! each vertex. It depends only on the index buffer, which a posed body shares with every
//! other pose, so it is computed once and reused by every per-pose [`super::Bvh`].

use crate::error::GeometryError;
use crate::mesh::TriMesh;

/// Marks an edge with no unique, consistently oriented triangle across it.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Edge and vertex adjacency of a triangle mesh.
///
/// Invariant: `opposite[t][e]` is the one other triangle holding edge `e` of `t` (corners
/// `e`, `(e + 1) % 3`) in the reverse direction, or [`NO_TRIANGLE`] when the edge is a
/// boundary, is shared by more than two triangles, or its neighbour is oriented the same
/// way; `fan[fan_start[v]..fan_start[v + 1]]` lists the triangles holding vertex `v`, in
/// increasing order; `vertex_is_manifold[v]` says that fan is one closed disc.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshTopology {
    triangles: Vec<[u32; 3]>,
    vertex_count: usize,
    opposite: Vec<[u32; 3]>,
    fan_start: Vec<u32>,
    fan: Vec<u32>,
    vertex_is_manifold: Vec<bool>,
}

impl MeshTopology {
    /// Connectivity of `mesh`, which is validated first (see [`TriMesh::validate`]).
    pub fn new(mesh: &TriMesh) -> Result<MeshTopology, GeometryError> {
        mesh.validate()?;
        let vertex_count = mesh.positions.len();
        let (fan_start, fan) = vertex_fans(&mesh.triangles, vertex_count);
        let mut topology = MeshTopology {
            triangles: mesh.triangles.clone(),
            vertex_count,
            opposite: Vec::new(),
            fan_start,
            fan,
            vertex_is_manifold: Vec::new(),
        };
        topology.opposite = (0..mesh.triangles.len())
            .map(|t| std::array::from_fn(|e| topology.find_opposite(t, e)))
            .collect();
        topology.vertex_is_manifold = (0..vertex_count)
            .map(|v| topology.fan_is_disc(v as u32))
            .collect();
        Ok(topology)
    }

    /// True when this topology was computed for `mesh`'s index buffer.
    pub fn matches(&self, mesh: &TriMesh) -> bool {
        self.vertex_count == mesh.positions.len() && self.triangles == mesh.triangles
    }

    /// The triangle across edge `edge` of `triangle`, or [`NO_TRIANGLE`].
    pub fn opposite(&self, triangle: u32, edge: u8) -> u32 {
        self.opposite[triangle as usize][edge as usize]
    }

    /// Triangles holding `vertex`.
    pub fn fan(&self, vertex: u32) -> &[u32] {
        let v = vertex as usize;
        &self.fan[self.fan_start[v] as usize..self.fan_start[v + 1] as usize]
    }

    /// True when the triangles around `vertex` form one closed disc.
    pub fn vertex_is_manifold(&self, vertex: u32) -> bool {
        self.vertex_is_manifold[vertex as usize]
    }

    /// True when every edge has exactly one oppositely oriented neighbour and every vertex
    /// fan is a disc: a closed, oriented 2-manifold (self-intersections are still allowed).
    pub fn is_closed_manifold(&self) -> bool {
        self.opposite
            .iter()
            .all(|o| o.iter().all(|&t| t != NO_TRIANGLE))
            && self
                .vertex_is_manifold
                .iter()
                .enumerate()
                .all(|(v, &disc)| disc || self.fan(v as u32).is_empty())
    }

    pub(crate) fn triangle(&self, triangle: u32) -> [u32; 3] {
        self.triangles[triangle as usize]
    }

    fn find_opposite(&self, triangle: usize, edge: usize) -> u32 {
        let corners = self.triangles[triangle];
        let (from, to) = (corners[edge], corners[(edge + 1) % 3]);
        let mut found = NO_TRIANGLE;
        for &other in self.fan(from) {
            if other as usize == triangle {
                continue;
            }
            let o = self.triangles[other as usize];
            if !o.contains(&to) {
                continue;
            }
            let reversed = (0..3).any(|k| o[k] == to && o[(k + 1) % 3] == from);
            if !reversed || found != NO_TRIANGLE {
                // Same orientation, or a third triangle on the edge: no unique neighbour.
                return NO_TRIANGLE;
            }
            found = other;
        }
        found
    }

    /// Walks around `vertex` across edges; a disc returns to its start after visiting
    /// every triangle of the fan exactly once.
    fn fan_is_disc(&self, vertex: u32) -> bool {
        let fan = self.fan(vertex);
        let Some(&start) = fan.first() else {
            return false;
        };
        let mut current = start;
        for _ in 0..fan.len() {
            let corners = self.triangles[current as usize];
            let Some(corner) = corners.iter().position(|&c| c == vertex) else {
                return false;
            };
            // Edge `corner` leaves the vertex; the neighbour across it also holds it.
            current = self.opposite[current as usize][corner];
            if current == NO_TRIANGLE {
                return false;
            }
            if current == start {
                return true;
            }
        }
        false
    }
}

/// Compressed vertex-to-triangle lists, by a counting sort over the index buffer.
fn vertex_fans(triangles: &[[u32; 3]], vertex_count: usize) -> (Vec<u32>, Vec<u32>) {
    let mut fan_start = vec![0u32; vertex_count + 1];
    for t in triangles {
        for &v in t {
            fan_start[v as usize + 1] += 1;
        }
    }
    for v in 0..vertex_count {
        fan_start[v + 1] += fan_start[v];
    }
    let mut fill = fan_start.clone();
    let mut fan = vec![0u32; triangles.len() * 3];
    for (t, corners) in triangles.iter().enumerate() {
        for &v in corners {
            fan[fill[v as usize] as usize] = t as u32;
            fill[v as usize] += 1;
        }
    }
    (fan_start, fan)
}
