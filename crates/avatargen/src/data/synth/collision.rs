//! A cheap "does this pose pass a limb through the body?" test for the pose sampler.
//!
//! Each bone carries a capsule (the segment between its posed joints) sized from the rest
//! body to lie well inside the surface: 80% of the 10th-percentile distance of the bone's
//! own vertices to it. Vertices of the forearms and hands, upper arms, shins and thighs
//! are tested against the capsules of the parts they must not enter (the torso and head,
//! the other limbs; never their own or adjacent bones). Touching the skin is allowed; a
//! pose is rejected when more than [`DEEP_CONTACT_LIMIT`] vertices of one part are inside
//! a foreign capsule, i.e. a limb is centimetres deep in another part.

use avatargen_body::skeleton::NUM_JOINTS;

/// Vertices of one part allowed inside foreign capsules (stray skinning artefacts).
pub const DEEP_CONTACT_LIMIT: usize = 10;

struct Capsule {
    a: usize,
    b: usize,
    /// Extends the segment beyond `b` by this fraction of its length (the head).
    extend: f32,
    radius: f32,
}

struct Group {
    vertices: Vec<u32>,
    against: Vec<usize>,
}

pub struct CollisionModel {
    capsules: Vec<Capsule>,
    groups: Vec<Group>,
}

// Capsule indices.
const TORSO: [usize; 4] = [0, 1, 2, 3];
const HEAD: usize = 4;
const THIGH: [usize; 2] = [5, 6];
const SHIN: [usize; 2] = [7, 8];
const UPPER_ARM: [usize; 2] = [9, 10];
const FOREARM: [usize; 2] = [11, 12];

impl CollisionModel {
    /// Builds the capsules from a rest body (vertices, 24 joints, skinning weights).
    pub fn new(rest: &[[f32; 3]], joints: &[[f32; 3]], weights: &[[f32; NUM_JOINTS]]) -> Self {
        let dominant: Vec<usize> = weights.iter().map(argmax).collect();
        // (a, b, extend, owner joints) per capsule, in the index order above.
        let specs: [(usize, usize, f32, &[usize]); 13] = [
            (0, 3, 0.0, &[0]),
            (3, 6, 0.0, &[3]),
            (6, 9, 0.0, &[6]),
            (9, 12, 0.0, &[9]),
            (12, 15, 1.0, &[15]),
            (1, 4, 0.0, &[1]),
            (2, 5, 0.0, &[2]),
            (4, 7, 0.0, &[4]),
            (5, 8, 0.0, &[5]),
            (16, 18, 0.0, &[16]),
            (17, 19, 0.0, &[17]),
            (18, 20, 0.0, &[18]),
            (19, 21, 0.0, &[19]),
        ];
        let capsules = specs
            .iter()
            .map(|&(a, b, extend, owners)| {
                let (p, q) = segment(joints, a, b, extend);
                let mut d: Vec<f32> = rest
                    .iter()
                    .zip(&dominant)
                    .filter(|(_, j)| owners.contains(j))
                    .map(|(v, _)| distance_to_segment(*v, p, q))
                    .collect();
                d.sort_by(f32::total_cmp);
                let radius = d.get(d.len() / 10).copied().unwrap_or(0.0) * 0.8;
                Capsule {
                    a,
                    b,
                    extend,
                    radius,
                }
            })
            .collect();
        let members = |joints: &[usize]| -> Vec<u32> {
            (0..rest.len() as u32)
                .filter(|&v| joints.contains(&dominant[v as usize]))
                .collect()
        };
        let mut groups = Vec::new();
        for s in 0..2 {
            let o = 1 - s;
            // SMPL's left joints are odd-offset pairs: elbow 18/19, wrist 20/21, hand 22/23.
            let mut against = TORSO.to_vec();
            against.extend([
                HEAD,
                THIGH[0],
                THIGH[1],
                SHIN[0],
                SHIN[1],
                UPPER_ARM[o],
                FOREARM[o],
            ]);
            groups.push(Group {
                vertices: members(&[18 + s, 20 + s, 22 + s]),
                against,
            });
            groups.push(Group {
                vertices: members(&[16 + s]),
                against: vec![TORSO[0], TORSO[1], HEAD, UPPER_ARM[o], FOREARM[o]],
            });
            groups.push(Group {
                vertices: members(&[4 + s, 7 + s, 10 + s]),
                against: vec![THIGH[o], SHIN[o]],
            });
            groups.push(Group {
                vertices: members(&[1 + s]),
                against: vec![THIGH[o]],
            });
        }
        CollisionModel { capsules, groups }
    }

    /// The largest number of one part's vertices inside a foreign capsule.
    pub fn deep_contacts(&self, vertices: &[[f32; 3]], joints: &[[f32; 3]]) -> usize {
        let segments: Vec<([f32; 3], [f32; 3])> = self
            .capsules
            .iter()
            .map(|c| segment(joints, c.a, c.b, c.extend))
            .collect();
        self.groups
            .iter()
            .flat_map(|g| {
                let segments = &segments;
                g.against.iter().map(move |&c| {
                    let (p, q) = segments[c];
                    let r = self.capsules[c].radius;
                    g.vertices
                        .iter()
                        .filter(|&&v| distance_to_segment(vertices[v as usize], p, q) < r)
                        .count()
                })
            })
            .max()
            .unwrap_or(0)
    }

    pub fn collides(&self, vertices: &[[f32; 3]], joints: &[[f32; 3]]) -> bool {
        self.deep_contacts(vertices, joints) > DEEP_CONTACT_LIMIT
    }
}

fn argmax(w: &[f32; NUM_JOINTS]) -> usize {
    (0..NUM_JOINTS)
        .max_by(|&a, &b| w[a].total_cmp(&w[b]))
        .unwrap_or(0)
}

fn segment(joints: &[[f32; 3]], a: usize, b: usize, extend: f32) -> ([f32; 3], [f32; 3]) {
    let p = joints[a];
    let q = joints[b];
    let q = std::array::from_fn(|k| q[k] + (q[k] - p[k]) * extend);
    (p, q)
}

fn distance_to_segment(v: [f32; 3], p: [f32; 3], q: [f32; 3]) -> f32 {
    let d: [f32; 3] = std::array::from_fn(|k| q[k] - p[k]);
    let w: [f32; 3] = std::array::from_fn(|k| v[k] - p[k]);
    let dd: f32 = d.iter().map(|x| x * x).sum();
    let t = if dd > 0.0 {
        (d.iter().zip(&w).map(|(a, b)| a * b).sum::<f32>() / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let e: [f32; 3] = std::array::from_fn(|k| w[k] - t * d[k]);
    e.iter().map(|x| x * x).sum::<f32>().sqrt()
}
