//! Generalised winding number (Jacobson, Kavan & Sorkine-Hornung 2013) of the mesh at a
//! point: the signed solid angle of the surface seen from the point over 4 pi. It is 1
//! inside a closed outward-oriented surface and 0 outside, counts overlapping parts once
//! each (2 where two closed parts overlap), and degrades gracefully on holes, which is
//! what makes it the reference for inside/outside on imperfect meshes.
//!
//! Fast evaluation after Barill et al. 2018 ("Fast winding numbers for soups and
//! clouds"): a BVH node whose triangles all lie within radius `r` of their area-weighted
//! centre `c` is replaced, for a query farther than `beta * r` from `c`, by a dipole at
//! `c` with the node's summed area vector (the first-order term of their expansion).
//! Nearer nodes are opened, and leaves are summed exactly.
//!
//! Accuracy: a dipole's relative error is of order `(r / d)^2 < 1 / beta^2`, and only
//! nodes far away (small solid angles) are approximated; on the body-like test mesh,
//! `beta = 2` stays within about 1e-2 of the exact sum in the 15 cm band and `beta = 1.5`
//! within a few 1e-2, far below the 0.5 that separates inside from outside. Larger
//! `beta` is more exact and slower.

use rayon::prelude::*;

use super::boxtree::{BoxTree, Link, STACK_DEPTH};
use super::triangle::solid_angle_fraction;
use super::{Bvh, QUERY_CHUNK};
use crate::vec3::{self, Vec3};

/// Accuracy parameter of the fast winding number used by default (Barill et al. use 2).
pub const DEFAULT_BETA: f32 = 2.0;

/// First-order summary of the triangles under one BVH node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Dipole {
    /// Area-weighted centre of the triangles.
    centre: Vec3,
    /// Sum of the triangles' area vectors (normal times area).
    area_vector: Vec3,
    /// Sum of the triangles' areas (weights for combining centres).
    area: f32,
    /// Every corner of every triangle lies within this distance of `centre`.
    radius: f32,
}

/// Dipoles of both children of every node (`children[n][c]`) and of the whole mesh.
#[derive(Debug)]
pub(super) struct WindingData {
    children: Vec<[Dipole; 2]>,
    root: Dipole,
}

/// Dipoles of both children of every node, and of the root. Nodes are stored in
/// pre-order, so a node's children sit after it and a backward pass sees them first.
pub(super) fn node_dipoles(tree: &BoxTree, corners: &[[Vec3; 3]]) -> WindingData {
    let empty = Dipole {
        centre: [0.0; 3],
        area_vector: [0.0; 3],
        area: 0.0,
        radius: 0.0,
    };
    let mut dipoles = vec![[empty; 2]; tree.nodes.len()];
    let of_link = |link: Link, dipoles: &[[Dipole; 2]]| {
        if link.is_leaf() {
            leaf_dipole(&corners[link.items()])
        } else {
            let [left, right] = dipoles[link.first as usize];
            merge(left, right)
        }
    };
    for i in (0..tree.nodes.len()).rev() {
        let children = tree.nodes[i].child;
        dipoles[i] = [
            of_link(children[0], &dipoles),
            of_link(children[1], &dipoles),
        ];
    }
    let root = of_link(tree.root, &dipoles);
    WindingData {
        children: dipoles,
        root,
    }
}

fn leaf_dipole(triangles: &[[Vec3; 3]]) -> Dipole {
    let mut area_vector = [0.0; 3];
    let mut area = 0.0;
    let mut weighted = [0.0; 3];
    for &[a, b, c] in triangles {
        let n = vec3::scale(vec3::cross(vec3::sub(b, a), vec3::sub(c, a)), 0.5);
        let a_t = vec3::norm(n);
        let centroid = vec3::scale(vec3::add(vec3::add(a, b), c), 1.0 / 3.0);
        area_vector = vec3::add(area_vector, n);
        area += a_t;
        weighted = vec3::add(weighted, vec3::scale(centroid, a_t));
    }
    let centre = if area > 0.0 {
        vec3::scale(weighted, 1.0 / area)
    } else {
        triangles[0][0]
    };
    let radius = triangles
        .iter()
        .flatten()
        .map(|&p| vec3::distance_squared(p, centre))
        .fold(0.0f32, f32::max)
        .sqrt();
    Dipole {
        centre,
        area_vector,
        area,
        radius,
    }
}

fn merge(left: Dipole, right: Dipole) -> Dipole {
    let area = left.area + right.area;
    let centre = if area > 0.0 {
        vec3::scale(
            vec3::add(
                vec3::scale(left.centre, left.area),
                vec3::scale(right.centre, right.area),
            ),
            1.0 / area,
        )
    } else {
        left.centre
    };
    // A sphere around `centre` holding both children's spheres holds all their corners.
    let radius = (vec3::distance_squared(centre, left.centre).sqrt() + left.radius)
        .max(vec3::distance_squared(centre, right.centre).sqrt() + right.radius);
    Dipole {
        centre,
        area_vector: vec3::add(left.area_vector, right.area_vector),
        area,
        radius,
    }
}

impl Bvh {
    /// Fast generalised winding number at `query` with [`DEFAULT_BETA`]; NaN for a
    /// non-finite query.
    pub fn winding_number(&self, query: Vec3) -> f32 {
        self.winding_number_with_beta(query, DEFAULT_BETA)
    }

    /// Fast generalised winding number with accuracy parameter `beta` (nodes farther than
    /// `beta` times their radius are dipoles; `f32::INFINITY` gives the exact sum).
    pub fn winding_number_with_beta(&self, query: Vec3, beta: f32) -> f32 {
        if !query.iter().all(|c| c.is_finite()) {
            return f32::NAN;
        }
        self.fast_winding_number(query, beta, None)
    }

    /// Winding numbers of many queries in parallel.
    pub fn winding_numbers(&self, queries: &[Vec3], beta: f32) -> Vec<f32> {
        let mut out = vec![0.0; queries.len()];
        queries
            .par_chunks(QUERY_CHUNK)
            .zip(out.par_chunks_mut(QUERY_CHUNK))
            .for_each(|(q, o)| {
                for (q, o) in q.iter().zip(o) {
                    *o = self.winding_number_with_beta(*q, beta);
                }
            });
        out
    }

    /// The traversal; `skip` leaves out one triangle (by leaf position), for evaluating
    /// the winding number on that triangle itself, where its own solid angle is undefined.
    pub(super) fn fast_winding_number(&self, q: Vec3, beta: f32, skip: Option<usize>) -> f32 {
        let data = self
            .winding
            .get_or_init(|| node_dipoles(&self.tree, &self.corners));
        let beta_squared = beta * beta;
        let mut total = 0.0f32;
        let mut stack = [(Link::default(), data.root); STACK_DEPTH];
        stack[0].0 = self.tree.root;
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let (link, dipole) = stack[depth];
            let to_centre = vec3::sub(dipole.centre, q);
            let d2 = vec3::norm_squared(to_centre);
            if d2 > beta_squared * dipole.radius * dipole.radius {
                // Solid angle of a small area element: A . (c - q) / |c - q|^3.
                let inverse = 1.0 / (d2 * d2.sqrt());
                total += vec3::dot(dipole.area_vector, to_centre)
                    * inverse
                    * (0.25 * std::f32::consts::FRAC_1_PI);
                continue;
            }
            if link.is_leaf() {
                for position in link.items() {
                    if skip != Some(position) {
                        total += solid_angle_fraction(q, self.corners[position]);
                    }
                }
                continue;
            }
            let node = link.first as usize;
            let children = self.tree.nodes[node].child;
            let dipoles = data.children[node];
            stack[depth] = (children[0], dipoles[0]);
            stack[depth + 1] = (children[1], dipoles[1]);
            depth += 2;
        }
        total
    }
}
