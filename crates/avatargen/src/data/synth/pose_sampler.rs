//! Poses a fashion photo shows: standing variants, contrapposto, walking, arm motions.
//!
//! Poses are built from elementary rotations in the SMPL rest frame (T-pose, joint frames
//! world-aligned; axes of docs/architecture.md), written for the left side and mirrored for the right
//! (`M R M`, `M = diag(−1, 1, 1)`):
//!
//! - shoulder `Rx(−forward) · Rz(−down) · Rx(twist)`: `down` lowers the arm from the
//!   T-pose (≈1.3 hangs it at the side, negative raises it), `forward` swings it to the
//!   front, `twist` turns it about its own axis (which way the elbow bends);
//! - elbow `Ry(−flex)`: the forearm bends towards the front (for zero twist);
//! - hip `Rx(−flex) · Rz(abduct) · Ry(twist)`, knee `Rx(flex)` (the shin swings back),
//!   ankle `Rx(a)`; spine and neck `Rx(bend forward) · Rz(side) · Ry(turn)`.
//!
//! Every angle is drawn inside the anatomical range of its archetype (the constants
//! below) and then checked against [`MAX_ANGLE`], the largest total rotation each joint
//! accepts; a pose is also rejected when limbs pass deep through the body (see
//! `collision.rs`), and its sampler draws again.

use super::rotation::{chain, mirror, rx, ry, rz, to_axis_angle, Mat3};
use avatargen_body::skeleton::{MIRROR_JOINT, NUM_JOINTS};
use avatargen_body::BodyPose;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

// SMPL joint indices used here (left side; the right is the mirror).
const SPINE: [usize; 3] = [3, 6, 9];
const NECK: usize = 12;
const HEAD: usize = 15;
const L_HIP: usize = 1;
const L_KNEE: usize = 4;
const L_ANKLE: usize = 7;
const L_COLLAR: usize = 13;
const L_SHOULDER: usize = 16;
const L_ELBOW: usize = 18;
const L_WRIST: usize = 20;

/// Largest total rotation (radians) of each joint, SMPL order.
pub const MAX_ANGLE: [f32; NUM_JOINTS] = [
    0.6, // pelvis (global tilt/turn)
    1.5, 1.5, // hips
    0.5, // spine1
    2.3, 2.3, // knees
    0.5, // spine2
    0.9, 0.9, // ankles
    0.5, // spine3
    0.4, 0.4, // feet
    0.7, // neck
    0.5, 0.5, // collars
    0.8, // head
    2.4, 2.4, // shoulders
    2.3, 2.3, // elbows
    0.9, 0.9, // wrists
    0.5, 0.5, // hands
];

/// The archetype a pose was drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PoseKind {
    Standing,
    Contrapposto,
    Walking,
    ArmMotion,
    /// The safe pose used when every draw collided.
    Fallback,
    /// A pose the user gave (`--pose`), the same for every image.
    Given,
}

impl PoseKind {
    pub fn name(self) -> &'static str {
        match self {
            PoseKind::Given => "given",
            PoseKind::Standing => "standing",
            PoseKind::Contrapposto => "contrapposto",
            PoseKind::Walking => "walking",
            PoseKind::ArmMotion => "arm_motion",
            PoseKind::Fallback => "fallback",
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// Builds a pose joint by joint from rotation matrices.
struct Builder {
    rotations: [Mat3; NUM_JOINTS],
}

impl Builder {
    fn new() -> Self {
        Builder {
            rotations: [super::rotation::IDENTITY; NUM_JOINTS],
        }
    }

    /// Sets a left-side joint's rotation, or its mirror on the right.
    fn side(&mut self, side: Side, left_joint: usize, m: Mat3) {
        match side {
            Side::Left => self.rotations[left_joint] = m,
            Side::Right => self.rotations[MIRROR_JOINT[left_joint]] = mirror(&m),
        }
    }

    fn set(&mut self, joint: usize, m: Mat3) {
        self.rotations[joint] = m;
    }

    fn arm(&mut self, side: Side, arm: &Arm) {
        let shoulder = chain(&[rx(-arm.forward), rz(-arm.down), rx(arm.twist)]);
        // Above the horizontal the collar bone lifts part of the way.
        let lift = (-arm.down).max(0.0) * 0.3;
        self.side(side, L_COLLAR, rz(lift));
        self.side(side, L_SHOULDER, mul_rz_shoulder(shoulder, lift));
        self.side(side, L_ELBOW, ry(-arm.elbow));
        self.side(
            side,
            L_WRIST,
            chain(&[rx(arm.wrist[0]), ry(arm.wrist[1]), rz(arm.wrist[2])]),
        );
    }

    fn leg(&mut self, side: Side, leg: &Leg) {
        self.side(
            side,
            L_HIP,
            chain(&[rx(-leg.flex), rz(leg.abduct), ry(leg.twist)]),
        );
        self.side(side, L_KNEE, rx(leg.knee));
        self.side(side, L_ANKLE, rx(leg.ankle));
    }

    /// Spreads a bend (forward, side, turn) over the three spine joints.
    fn spine(&mut self, bend: f64, side: f64, turn: f64) {
        for (joint, share) in SPINE.iter().zip([0.4, 0.3, 0.3]) {
            self.set(
                *joint,
                chain(&[rx(bend * share), rz(side * share), ry(turn * share)]),
            );
        }
    }

    fn head(&mut self, nod: f64, turn: f64, tilt: f64) {
        self.set(
            NECK,
            chain(&[rx(nod * 0.4), rz(tilt * 0.4), ry(turn * 0.4)]),
        );
        self.set(
            HEAD,
            chain(&[rx(nod * 0.6), rz(tilt * 0.6), ry(turn * 0.6)]),
        );
    }

    fn finish(self, betas: Vec<f32>) -> BodyPose {
        let mut pose = BodyPose {
            betas,
            ..BodyPose::default()
        };
        for (joint, m) in self.rotations.iter().enumerate() {
            pose.set_joint(joint, to_axis_angle(m));
        }
        pose
    }
}

/// The collar already lifted the arm by `lift` about z; the shoulder does the rest.
fn mul_rz_shoulder(shoulder: Mat3, lift: f64) -> Mat3 {
    super::rotation::mul(&rz(-lift), &shoulder)
}

/// Left-arm parameters (see the module documentation).
#[derive(Debug, Clone, Copy)]
struct Arm {
    down: f64,
    forward: f64,
    twist: f64,
    elbow: f64,
    wrist: [f64; 3],
}

#[derive(Debug, Clone, Copy)]
struct Leg {
    flex: f64,
    abduct: f64,
    twist: f64,
    knee: f64,
    ankle: f64,
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.gen_range(lo..hi)
}

/// A normal draw (Box–Muller), clamped to ±3σ so limits hold by construction.
pub fn normal(rng: &mut ChaCha8Rng, mean: f64, sigma: f64) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
    mean + sigma * z.clamp(-3.0, 3.0)
}

fn wrist(rng: &mut ChaCha8Rng) -> [f64; 3] {
    [
        normal(rng, 0.0, 0.1),
        normal(rng, 0.0, 0.15),
        normal(rng, 0.0, 0.15),
    ]
}

fn hanging_arm(rng: &mut ChaCha8Rng) -> Arm {
    Arm {
        down: uniform(rng, 1.1, 1.4),
        forward: normal(rng, 0.0, 0.12),
        twist: normal(rng, 0.0, 0.2),
        elbow: uniform(rng, 0.05, 0.5),
        wrist: wrist(rng),
    }
}

/// An arm doing something: raised sideways or forwards, waving, or a hand on the hip.
fn moving_arm(rng: &mut ChaCha8Rng) -> Arm {
    let wrist = wrist(rng);
    match rng.gen_range(0..4) {
        0 => Arm {
            down: uniform(rng, -0.9, 0.7),
            forward: normal(rng, 0.0, 0.3),
            twist: normal(rng, 0.0, 0.2),
            elbow: uniform(rng, 0.0, 0.5),
            wrist,
        },
        1 => Arm {
            down: uniform(rng, 1.0, 1.4),
            forward: uniform(rng, 0.5, 1.4),
            twist: normal(rng, 0.0, 0.2),
            elbow: uniform(rng, 0.0, 0.9),
            wrist,
        },
        2 => Arm {
            down: uniform(rng, -0.2, 0.35),
            forward: uniform(rng, 0.0, 0.35),
            twist: -std::f64::consts::FRAC_PI_2 * uniform(rng, 0.8, 1.1),
            elbow: uniform(rng, 1.2, 1.9),
            wrist,
        },
        _ => Arm {
            down: uniform(rng, 0.8, 1.0),
            forward: -uniform(rng, 0.1, 0.35),
            twist: uniform(rng, 1.3, 1.7),
            elbow: uniform(rng, 1.1, 1.45),
            wrist,
        },
    }
}

fn standing_leg(rng: &mut ChaCha8Rng) -> Leg {
    let flex = normal(rng, 0.0, 0.05);
    Leg {
        flex,
        abduct: uniform(rng, 0.0, 0.12),
        twist: normal(rng, 0.0, 0.1),
        knee: uniform(rng, 0.0, 0.08),
        ankle: flex * 0.8 + normal(rng, 0.0, 0.03),
    }
}

/// Draws one pose (shape `betas`) of a random archetype, mirrored half of the time.
pub fn sample_pose(rng: &mut ChaCha8Rng, betas: &[f32]) -> (BodyPose, PoseKind) {
    let mut b = Builder::new();
    let roll = rng.gen::<f64>();
    let kind = if roll < 0.3 {
        PoseKind::Standing
    } else if roll < 0.5 {
        PoseKind::Contrapposto
    } else if roll < 0.75 {
        PoseKind::Walking
    } else {
        PoseKind::ArmMotion
    };
    let mut global = chain(&[ry(normal(rng, 0.0, 0.12)), rx(normal(rng, 0.0, 0.02))]);
    match kind {
        PoseKind::Standing | PoseKind::ArmMotion | PoseKind::Fallback | PoseKind::Given => {
            for side in [Side::Left, Side::Right] {
                let leg = standing_leg(rng);
                b.leg(side, &leg);
            }
            let (left, right) = if kind == PoseKind::ArmMotion {
                match rng.gen_range(0..3) {
                    0 => (moving_arm(rng), hanging_arm(rng)),
                    1 => (hanging_arm(rng), moving_arm(rng)),
                    _ => (moving_arm(rng), moving_arm(rng)),
                }
            } else {
                (hanging_arm(rng), hanging_arm(rng))
            };
            b.arm(Side::Left, &left);
            b.arm(Side::Right, &right);
            b.spine(
                normal(rng, 0.02, 0.05),
                normal(rng, 0.0, 0.04),
                normal(rng, 0.0, 0.08),
            );
        }
        PoseKind::Contrapposto => {
            // Weight on the right leg: the pelvis drops towards the free left leg, the
            // standing leg stays vertical, the spine bends back over the standing leg.
            let tilt = uniform(rng, 0.04, 0.1);
            global = super::rotation::mul(&global, &rz(-tilt));
            let flex = uniform(rng, 0.05, 0.3);
            let knee = uniform(rng, 0.15, 0.5);
            b.leg(
                Side::Left,
                &Leg {
                    flex,
                    abduct: tilt + uniform(rng, 0.0, 0.08),
                    twist: normal(rng, 0.0, 0.15),
                    knee,
                    ankle: (flex - knee) * 0.7,
                },
            );
            b.leg(
                Side::Right,
                &Leg {
                    flex: normal(rng, 0.0, 0.04),
                    abduct: -tilt + uniform(rng, 0.0, 0.05),
                    twist: normal(rng, 0.0, 0.1),
                    knee: uniform(rng, 0.0, 0.05),
                    ankle: normal(rng, 0.0, 0.03),
                },
            );
            let left = if rng.gen_bool(0.3) {
                moving_arm(rng)
            } else {
                hanging_arm(rng)
            };
            let right = if rng.gen_bool(0.3) {
                moving_arm(rng)
            } else {
                hanging_arm(rng)
            };
            b.arm(Side::Left, &left);
            b.arm(Side::Right, &right);
            b.spine(
                normal(rng, 0.0, 0.04),
                tilt * uniform(rng, 1.0, 1.6),
                normal(rng, 0.0, 0.1),
            );
        }
        PoseKind::Walking => {
            let phase = uniform(rng, 0.0, std::f64::consts::TAU);
            let stride = uniform(rng, 0.25, 0.5);
            let swing = uniform(rng, 0.5, 1.0);
            for (side, sign) in [(Side::Left, 1.0), (Side::Right, -1.0)] {
                let flex = sign * stride * phase.sin();
                let knee = if flex < 0.0 {
                    uniform(rng, 0.1, 0.3) + 0.8 * -flex
                } else {
                    uniform(rng, 0.05, 0.2) + 0.3 * flex
                };
                b.leg(
                    side,
                    &Leg {
                        flex,
                        abduct: uniform(rng, 0.0, 0.06),
                        twist: normal(rng, 0.0, 0.08),
                        knee,
                        ankle: (flex - knee) * 0.6,
                    },
                );
                // The arm swings against its leg.
                let forward = -flex * swing;
                b.arm(
                    side,
                    &Arm {
                        down: uniform(rng, 1.15, 1.4),
                        forward,
                        twist: normal(rng, 0.0, 0.15),
                        elbow: uniform(rng, 0.15, 0.6) + forward.max(0.0) * 0.6,
                        wrist: wrist(rng),
                    },
                );
            }
            global = super::rotation::mul(&global, &rx(uniform(rng, 0.0, 0.06)));
            b.spine(
                normal(rng, 0.02, 0.03),
                normal(rng, 0.0, 0.03),
                -0.25 * stride * phase.sin(),
            );
        }
    }
    b.head(
        normal(rng, 0.05, 0.1),
        normal(rng, 0.0, 0.25),
        normal(rng, 0.0, 0.08),
    );
    b.set(0, global);
    let mut pose = b.finish(betas.to_vec());
    if rng.gen_bool(0.5) {
        pose = pose.mirrored();
    }
    (pose, kind)
}

/// The pose used when draws keep colliding: relaxed standing, arms well clear.
pub fn fallback_pose(betas: &[f32]) -> BodyPose {
    let mut b = Builder::new();
    let arm = Arm {
        down: 1.15,
        forward: 0.0,
        twist: 0.0,
        elbow: 0.2,
        wrist: [0.0; 3],
    };
    b.arm(Side::Left, &arm);
    b.arm(Side::Right, &arm);
    let leg = Leg {
        flex: 0.0,
        abduct: 0.06,
        twist: 0.0,
        knee: 0.0,
        ankle: 0.0,
    };
    b.leg(Side::Left, &leg);
    b.leg(Side::Right, &leg);
    b.finish(betas.to_vec())
}

/// Whether every joint's rotation is within [`MAX_ANGLE`].
pub fn within_limits(pose: &BodyPose) -> bool {
    (0..NUM_JOINTS).all(|j| {
        let a = pose.joint(j);
        (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() <= MAX_ANGLE[j]
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_stay_within_limits_and_cover_every_archetype() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut kinds = std::collections::HashSet::new();
        let mut within = 0;
        for _ in 0..400 {
            let (pose, kind) = sample_pose(&mut rng, &[0.0; 10]);
            kinds.insert(kind);
            within += within_limits(&pose) as usize;
            assert!(pose.body_pose.iter().all(|v| v.is_finite()));
        }
        assert_eq!(kinds.len(), 4);
        assert!(within >= 390, "{within}");
        assert!(within_limits(&fallback_pose(&[0.0; 10])));
    }
}
