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
//!   triangle or meets a corner neighbour beyond their shared corner (a fold at a
//!   joint), a boundary or non-manifold edge or vertex, or a centroid value that is not
//!   near a half integer (an open mesh). The result equals `WindingNumber`'s sign but
//!   costs about as much as `PseudoNormal` once the cache is warm. Filling the cache
//!   costs a crossing test per touched triangle and a winding number per patch: an
//!   uncrossed triangle takes the value of an uncrossed edge neighbour already known (the
//!   two face the same region), so most never evaluate one. On the body-like test mesh
//!   that is a few tens of milliseconds of CPU per pose, against ~0.3 s for 200k queries.
//!
//! Measured on the body-like test mesh (points within 15 cm, 1M of them): the
//! pseudo-normal sign is wrong for ~5% of the points (its ellipsoids overlap far more
//! than a body's armpits), the hybrid and winding-number signs for none of 2000 checked
//! against the exact winding number; the hybrid runs at the pseudo-normal's speed and
//! several times the winding number's (`avatargen bench geometry`), hence the default.
//!
//! Points exactly on the surface (distance 0) may get either sign.

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::OnceLock;

use super::topology::NO_TRIANGLE;
use super::triangle::{triangles_cross, triangles_cross_beyond_corner};
use super::winding::DEFAULT_BETA;
use super::{validate_bound, Bvh, ClosestPoint, Feature};
use crate::error::GeometryError;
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

/// A signed distance with the closest point it was measured to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignedClosestPoint {
    pub signed_distance: f32,
    /// `None` beyond the truncation distance or for a non-finite query.
    pub closest: Option<ClosestPoint>,
}

fn validate_options(options: &SignedDistanceOptions) -> Result<(), GeometryError> {
    validate_bound(options.max_distance, "signed-distance")?;
    if options.beta.is_nan() || options.beta <= 0.0 {
        return Err(GeometryError::Invalid(format!(
            "winding-number beta must be positive, got {}",
            options.beta
        )));
    }
    Ok(())
}

/// Cached sheet state: not computed yet.
const SHEET_UNKNOWN: i32 = i32::MIN;
/// Cached sheet state: the shortcut does not hold, evaluate the query's winding number.
const SHEET_SUSPECT: i32 = i32::MIN + 1;
/// A centroid winding number farther than this from a half integer marks an open or
/// badly approximated neighbourhood.
const HALF_INTEGER_TOLERANCE: f32 = 0.25;

/// Per-pose data of the sign, made on the first signed query and filled as queries need.
///
/// Invariant: `positions_of_ids[t]` is the leaf position of mesh triangle `t` (the
/// inverse of the BVH's `items[i].1`); `vertex_normals[v]`, once set, is the
/// angle-weighted sum of the unit face normals around `v` (not normalised: only its
/// direction is used); `sheets[t]` is `SHEET_UNKNOWN`, `SHEET_SUSPECT` or the winding
/// number just outside triangle `t`.
#[derive(Debug)]
pub(super) struct SignData {
    positions_of_ids: Vec<u32>,
    vertex_normals: Vec<OnceLock<Vec3>>,
    sheets: Vec<AtomicI32>,
}

impl SignData {
    fn new(bvh: &Bvh) -> SignData {
        let mut positions_of_ids = vec![0; bvh.items.len()];
        for (position, &(_, t)) in bvh.items.iter().enumerate() {
            positions_of_ids[t as usize] = position as u32;
        }
        SignData {
            positions_of_ids,
            vertex_normals: (0..bvh.vertex_count).map(|_| OnceLock::new()).collect(),
            sheets: (0..bvh.items.len())
                .map(|_| AtomicI32::new(SHEET_UNKNOWN))
                .collect(),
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
        validate_options(options)?;
        if out.len() != queries.len() {
            return Err(GeometryError::Invalid(format!(
                "signed distance of {} queries needs a buffer of {}, got {}",
                queries.len(),
                queries.len(),
                out.len()
            )));
        }
        let bound = options.max_distance.unwrap_or(f32::INFINITY);
        self.map_coherent(queries, out, bound, |q, closest| {
            self.signed_from(q, closest, options).0
        });
        Ok(())
    }

    /// Signed distances together with the closest points they were measured to, for
    /// callers that need both (the body SDF and its gradient direction): one search per
    /// query instead of two. `closest` is `None` beyond `max_distance`.
    pub fn signed_closest_points(
        &self,
        queries: &[Vec3],
        options: &SignedDistanceOptions,
    ) -> Result<Vec<SignedClosestPoint>, GeometryError> {
        validate_options(options)?;
        let empty = SignedClosestPoint {
            signed_distance: f32::NAN,
            closest: None,
        };
        let mut out = vec![empty; queries.len()];
        let bound = options.max_distance.unwrap_or(f32::INFINITY);
        self.map_coherent(queries, &mut out, bound, |q, closest| {
            let (signed_distance, closest) = self.signed_from(q, closest, options);
            SignedClosestPoint {
                signed_distance,
                closest,
            }
        });
        Ok(out)
    }

    fn signed_distance_unchecked(&self, q: Vec3, options: &SignedDistanceOptions) -> f32 {
        self.signed_and_closest(q, options).0
    }

    /// Signed distance and the closest point behind it (`None` beyond the truncation
    /// distance or for a non-finite query).
    fn signed_and_closest(
        &self,
        q: Vec3,
        options: &SignedDistanceOptions,
    ) -> (f32, Option<ClosestPoint>) {
        let bound = options.max_distance.unwrap_or(f32::INFINITY);
        let closest = self.closest_point_within(q, bound);
        self.signed_from(q, closest, options)
    }

    /// [`Bvh::signed_and_closest`] given the closest point within the truncation
    /// distance.
    fn signed_from(
        &self,
        q: Vec3,
        closest: Option<ClosestPoint>,
        options: &SignedDistanceOptions,
    ) -> (f32, Option<ClosestPoint>) {
        if !q.iter().all(|c| c.is_finite()) {
            return (f32::NAN, None);
        }
        let bound = options.max_distance.unwrap_or(f32::INFINITY);
        let Some(closest) = closest else {
            // Farther than the truncation distance: no closest feature to judge by.
            let inside = self.fast_winding_number(q, options.beta, None) >= 0.5;
            return (if inside { -bound } else { bound }, None);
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
        let signed = if inside { -distance } else { distance };
        (signed, Some(closest))
    }

    fn sign_data(&self) -> &SignData {
        self.sign.get_or_init(|| SignData::new(self))
    }

    /// Dot product of (query - closest point) with the pseudo-normal of the closest
    /// feature: positive on the outer side of the local sheet.
    fn pseudo_normal_side(&self, q: Vec3, closest: &ClosestPoint) -> f32 {
        let t = closest.triangle;
        let normal = match closest.feature {
            Feature::Face => self.face_normal(t),
            Feature::Edge(e) => {
                let own = self.face_normal(t);
                match self.topology.opposite(t, e) {
                    NO_TRIANGLE => own,
                    other => vec3::add(own, self.face_normal(other)),
                }
            }
            Feature::Vertex(corner) => {
                let v = self.topology.triangle(t)[corner as usize];
                *self.sign_data().vertex_normals[v as usize].get_or_init(|| self.vertex_normal(v))
            }
        };
        vec3::dot(vec3::sub(q, closest.point), normal)
    }

    /// Corners of mesh triangle `t`.
    fn corners_of(&self, t: u32) -> [Vec3; 3] {
        self.corners[self.sign_data().positions_of_ids[t as usize] as usize]
    }

    /// Unit normal of mesh triangle `t` (counter-clockwise corners face it).
    fn face_normal(&self, t: u32) -> Vec3 {
        let [a, b, c] = self.corners_of(t);
        vec3::normalize(vec3::cross(vec3::sub(b, a), vec3::sub(c, a)))
    }

    /// Angle-weighted pseudo-normal of vertex `v` (Bærentzen & Aanæs): the unit normals
    /// of the triangles around it, each weighted by the triangle's angle at `v`.
    fn vertex_normal(&self, v: u32) -> Vec3 {
        let mut sum = [0.0f32; 3];
        for &t in self.topology.fan(v) {
            let corners = self.corners_of(t);
            let Some(k) = self.topology.triangle(t).iter().position(|&u| u == v) else {
                continue;
            };
            let (here, next, previous) = (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
            let (u, w) = (vec3::sub(next, here), vec3::sub(previous, here));
            let cross = vec3::cross(u, w);
            let twice_area = vec3::norm(cross);
            // atan2(|u x w|, u . w) stays accurate near 0 and pi, unlike acos.
            let angle = twice_area.atan2(vec3::dot(u, w));
            // A triangle a pose squeezed flat has no normal to contribute.
            if twice_area > 0.0 {
                sum = vec3::add(sum, vec3::scale(cross, angle / twice_area));
            }
        }
        sum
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
        let cell = &self.sign_data().sheets[t as usize];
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
        let position = self.sign_data().positions_of_ids[t as usize] as usize;
        let own = self.corners[position];
        if self.crosses_another_triangle(t, position) {
            return SHEET_SUSPECT;
        }
        // Two uncrossed triangles sharing a manifold edge face the same region on their
        // outer sides, so a neighbour's value saves the winding number.
        for e in 0..3 {
            let neighbour = self.topology.opposite(t, e);
            let known = self.sign_data().sheets[neighbour as usize].load(Ordering::Relaxed);
            if known != SHEET_UNKNOWN && known != SHEET_SUSPECT {
                return known;
            }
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
    /// shares none of its vertices, or meets one that shares a single corner anywhere
    /// but at that corner.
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
            let other_vertices = self.topology.triangle(self.id(other));
            let shared: Vec<(usize, usize)> = (0..3)
                .filter_map(|i| {
                    let j = other_vertices.iter().position(|&v| v == own_vertices[i])?;
                    Some((i, j))
                })
                .collect();
            crosses = match shared.as_slice() {
                [] => triangles_cross(own, self.corners[other]),
                // A neighbour around one corner can still fold through this triangle
                // (a joint's skin pinched by the pose); an edge neighbour meets it only
                // along the shared edge.
                [(i, j)] => triangles_cross_beyond_corner(own, *i, self.corners[other], *j),
                _ => false,
            };
        });
        crosses
    }
}
