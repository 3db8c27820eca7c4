//! Signed distance to the mesh: negative inside, positive outside, magnitude the distance
//! to the closest point. The magnitude is exact (closest point over all triangles); the
//! sign is where meshes bite, because the default body is closed but self-intersecting.
//!
//! # Sign methods
//!
//! * [`SignMethod::PseudoNormal`]: the side of the angle-weighted pseudo-normal at the
//!   closest feature (face normal, the sum of the two face normals at an edge, the
//!   angle-weighted vertex normal; Bærentzen & Aanæs 2005). Exact for closed embedded
//!   meshes and nearly free, but it only knows the local sheet: where two parts overlap
//!   (an arm sunk into the torso), a point inside one part whose closest point lies on the
//!   buried sheet of the other part is on that sheet's outer side and is reported
//!   outside. It never errs the other way for overlapping closed parts, and it is also
//!   unreliable on holes and non-manifold edges.
//! * [`SignMethod::WindingNumber`]: inside when the fast generalised winding number at
//!   the query is at least 1/2 (see `winding`). Right on overlaps and holes, but it costs
//!   a second traversal of the tree per query.
//! * [`SignMethod::Hybrid`] (the default): the pseudo-normal side corrected by the winding
//!   number *of the sheet*. Off the surface, the winding number is constant in every
//!   region the surface does not cut, so for a query whose closest triangle `t` crosses no
//!   other triangle, the winding number at the query is the winding number just beside
//!   `t` on the side the pseudo-normal picks: `w_out(t)` on the outer side,
//!   `w_out(t) + 1` on the inner side. `w_out(t)` is an integer the first query to land
//!   on `t` computes (winding number at `t`'s centroid without `t`, minus 1/2) and caches.
//!   The query's own winding number is only evaluated where this argument does not hold:
//!   the closest feature touches a triangle that crosses or touches a non-neighbouring
//!   triangle, a boundary or non-manifold edge or vertex, or a centroid value that is not
//!   near a half integer (an open mesh). The result equals `WindingNumber`'s sign but
//!   costs about as much as `PseudoNormal` once the cache is warm.

use std::sync::atomic::{AtomicI32, Ordering};

use rayon::prelude::*;

use super::topology::{MeshTopology, NO_TRIANGLE};
use super::triangle::triangles_cross;
use super::winding::DEFAULT_BETA;
use super::{validate_bound, Bvh, ClosestPoint, Feature, QUERY_CHUNK};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// How the inside/outside sign of a signed distance is decided (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SignMethod {
    PseudoNormal,
    WindingNumber,
    #[default]
    Hybrid,
}

/// Options of batched signed distance queries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignedDistanceOptions {
    pub method: SignMethod,
    /// Truncation: points farther than this from the surface get `+max_distance` or
    /// `-max_distance` (sign by the winding number, as there is no closest feature to take
    /// a pseudo-normal from); the search for them stops early, which makes empty space
    /// cheap.
    pub max_distance: Option<f32>,
    /// Accuracy parameter of the fast winding number, > 0 ([`DEFAULT_BETA`]).
    pub beta: f32,
}

impl Default for SignedDistanceOptions {
    fn default() -> Self {
        SignedDistanceOptions {
            method: SignMethod::default(),
            max_distance: None,
            beta: DEFAULT_BETA,
        }
    }
}

/// Cached sheet state: not computed yet.
const SHEET_UNKNOWN: i32 = i32::MIN;
/// Cached sheet state: the shortcut does not hold, evaluate the query's winding number.
const SHEET_SUSPECT: i32 = i32::MIN + 1;
/// A centroid winding number farther than this from a half integer marks an open or
/// badly approximated neighbourhood.
const HALF_INTEGER_TOLERANCE: f32 = 0.25;

/// Per-pose data of the sign: normals and the lazily filled sheet cache.
///
/// Invariant: `face_normals[t]` is unit, `vertex_normals[v]` is the angle-weighted sum of
/// the unit normals around `v` (not normalised: only its direction is used), and
/// `sheets[t]` is `SHEET_UNKNOWN`, `SHEET_SUSPECT` or the winding number just outside
/// triangle `t`.
#[derive(Debug)]
pub(super) struct SignData {
    face_normals: Vec<Vec3>,
    vertex_normals: Vec<Vec3>,
    sheets: Vec<AtomicI32>,
}

impl SignData {
    pub(super) fn new(mesh: &TriMesh, corners: &[[Vec3; 3]], _topology: &MeshTopology) -> SignData {
        let mut face_normals = Vec::with_capacity(corners.len());
        let mut vertex_normals = vec![[0.0f32; 3]; mesh.positions.len()];
        for (indices, &[a, b, c]) in mesh.triangles.iter().zip(corners) {
            let cross = vec3::cross(vec3::sub(b, a), vec3::sub(c, a));
            let twice_area = vec3::norm(cross);
            let normal = vec3::scale(cross, 1.0 / twice_area);
            face_normals.push(normal);
            // Corner angles as atan2(|u x v|, u . v): |u x v| is twice the area at every
            // corner, and atan2 stays accurate for angles near 0 and pi, unlike acos.
            let angles = [
                twice_area.atan2(vec3::dot(vec3::sub(b, a), vec3::sub(c, a))),
                twice_area.atan2(vec3::dot(vec3::sub(c, b), vec3::sub(a, b))),
                twice_area.atan2(vec3::dot(vec3::sub(a, c), vec3::sub(b, c))),
            ];
            for (&v, angle) in indices.iter().zip(angles) {
                let n = &mut vertex_normals[v as usize];
                *n = vec3::add(*n, vec3::scale(normal, angle));
            }
        }
        let sheets = (0..corners.len())
            .map(|_| AtomicI32::new(SHEET_UNKNOWN))
            .collect();
        SignData {
            face_normals,
            vertex_normals,
            sheets,
        }
    }
}

impl Bvh {
    /// Signed distance at `query` with `method`, no truncation and [`DEFAULT_BETA`]; NaN
    /// for a non-finite query.
    pub fn signed_distance(&self, query: Vec3, method: SignMethod) -> f32 {
        self.signed_distance_unchecked(
            query,
            &SignedDistanceOptions {
                method,
                ..SignedDistanceOptions::default()
            },
        )
    }

    /// Signed distances of many queries in parallel. Errors for a negative or NaN
    /// `max_distance` or a `beta` that is not positive.
    pub fn signed_distances(
        &self,
        queries: &[Vec3],
        options: &SignedDistanceOptions,
    ) -> Result<Vec<f32>, GeometryError> {
        let mut out = vec![0.0; queries.len()];
        self.signed_distances_into(queries, options, &mut out)?;
        Ok(out)
    }

    /// [`Bvh::signed_distances`] into a caller-owned buffer of `queries.len()` values.
    pub fn signed_distances_into(
        &self,
        queries: &[Vec3],
        options: &SignedDistanceOptions,
        out: &mut [f32],
    ) -> Result<(), GeometryError> {
        validate_bound(options.max_distance, "signed-distance")?;
        if !(options.beta > 0.0) {
            return Err(GeometryError::Invalid(format!(
                "winding-number beta must be positive, got {}",
                options.beta
            )));
        }
        if out.len() != queries.len() {
            return Err(GeometryError::Invalid(format!(
                "signed distance of {} queries needs a buffer of {}, got {}",
                queries.len(),
                queries.len(),
                out.len()
            )));
        }
        queries
            .par_chunks(QUERY_CHUNK)
            .zip(out.par_chunks_mut(QUERY_CHUNK))
            .for_each(|(q, o)| {
                for (q, o) in q.iter().zip(o) {
                    *o = self.signed_distance_unchecked(*q, options);
                }
            });
        Ok(())
    }

    fn signed_distance_unchecked(&self, q: Vec3, options: &SignedDistanceOptions) -> f32 {
        if !q.iter().all(|c| c.is_finite()) {
            return f32::NAN;
        }
        let bound = options.max_distance.unwrap_or(f32::INFINITY);
        let Some(closest) = self.closest_point_within(q, bound) else {
            // Farther than the truncation distance: no closest feature to judge by.
            let inside = self.fast_winding_number(q, options.beta, None) >= 0.5;
            return if inside { -bound } else { bound };
        };
        let inside = match options.method {
            SignMethod::PseudoNormal => self.pseudo_normal_side(q, &closest) < 0.0,
            SignMethod::WindingNumber => self.fast_winding_number(q, options.beta, None) >= 0.5,
            SignMethod::Hybrid => match self.feature_sheet(&closest) {
                Some(outside_winding) => {
                    let on_inner_side = self.pseudo_normal_side(q, &closest) < 0.0;
                    outside_winding + i32::from(on_inner_side) >= 1
                }
                None => self.fast_winding_number(q, options.beta, None) >= 0.5,
            },
        };
        let distance = closest.distance_squared.sqrt();
        if inside {
            -distance
        } else {
            distance
        }
    }

    /// Dot product of (query - closest point) with the pseudo-normal of the closest
    /// feature: positive on the outer side of the local sheet.
    fn pseudo_normal_side(&self, q: Vec3, closest: &ClosestPoint) -> f32 {
        let t = closest.triangle;
        let normal = match closest.feature {
            Feature::Face => self.sign.face_normals[t as usize],
            Feature::Edge(e) => {
                let own = self.sign.face_normals[t as usize];
                match self.topology.opposite(t, e) {
                    NO_TRIANGLE => own,
                    other => vec3::add(own, self.sign.face_normals[other as usize]),
                }
            }
            Feature::Vertex(corner) => {
                let v = self.topology.triangle(t)[corner as usize];
                self.sign.vertex_normals[v as usize]
            }
        };
        vec3::dot(vec3::sub(q, closest.point), normal)
    }

    /// Winding number just outside the closest feature, when every triangle touching the
    /// feature is a trusted sheet with the same value; `None` sends the caller to the
    /// query's own winding number.
    fn feature_sheet(&self, closest: &ClosestPoint) -> Option<i32> {
        let t = closest.triangle;
        match closest.feature {
            Feature::Face => self.sheet(t),
            Feature::Edge(e) => {
                let other = self.topology.opposite(t, e);
                if other == NO_TRIANGLE {
                    return None;
                }
                let own = self.sheet(t)?;
                (self.sheet(other)? == own).then_some(own)
            }
            Feature::Vertex(corner) => {
                let v = self.topology.triangle(t)[corner as usize];
                if !self.topology.vertex_is_manifold(v) {
                    return None;
                }
                let own = self.sheet(t)?;
                self.topology
                    .fan(v)
                    .iter()
                    .all(|&u| self.sheet(u) == Some(own))
                    .then_some(own)
            }
        }
    }

    /// Cached winding number just outside triangle `t` (see the module notes), computing
    /// it on first use. Concurrent first uses compute the same value, so the race is
    /// harmless and results never depend on thread timing.
    fn sheet(&self, t: u32) -> Option<i32> {
        let cell = &self.sign.sheets[t as usize];
        let mut state = cell.load(Ordering::Relaxed);
        if state == SHEET_UNKNOWN {
            state = self.compute_sheet(t);
            cell.store(state, Ordering::Relaxed);
        }
        (state != SHEET_SUSPECT).then_some(state)
    }

    fn compute_sheet(&self, t: u32) -> i32 {
        if (0..3).any(|e| self.topology.opposite(t, e) == NO_TRIANGLE) {
            return SHEET_SUSPECT;
        }
        let position = self.positions_of_ids[t as usize] as usize;
        let own = self.corners[position];
        if self.crosses_another_triangle(t, position) {
            return SHEET_SUSPECT;
        }
        let centroid = vec3::scale(vec3::add(vec3::add(own[0], own[1]), own[2]), 1.0 / 3.0);
        let beside = self.fast_winding_number(centroid, DEFAULT_BETA, Some(position)) - 0.5;
        let rounded = beside.round();
        if (beside - rounded).abs() > HALF_INTEGER_TOLERANCE {
            return SHEET_SUSPECT;
        }
        rounded as i32
    }

    /// True when triangle `t` (at leaf `position`) crosses or touches a triangle that
    /// shares none of its vertices.
    fn crosses_another_triangle(&self, t: u32, position: usize) -> bool {
        let own = self.corners[position];
        let own_vertices = self.topology.triangle(t);
        let lo = vec3::min(vec3::min(own[0], own[1]), own[2]);
        let hi = vec3::max(vec3::max(own[0], own[1]), own[2]);
        let mut crosses = false;
        self.for_each_overlapping(lo, hi, |other| {
            if crosses || other == position {
                return;
            }
            let other_vertices = self.topology.triangle(self.ids[other]);
            if other_vertices.iter().any(|v| own_vertices.contains(v)) {
                return;
            }
            crosses = triangles_cross(own, self.corners[other]);
        });
        crosses
    }
}
