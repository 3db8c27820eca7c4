//! Which images a training run sees, in which order, flipped or not: a deterministic
//! function of the seed, so runs repeat and resume.
//!
//! **View yaw.** Fashion data is mostly front views; the paper re-balances viewpoints
//! (following EG3D). The yaw of an image is the angle, about the body's own up axis, from
//! the body's facing direction to the camera: `d = R_globalᵀ (camera centre − scale·transl)`
//! in body axes, `yaw = atan2(d.x, d.z)`: 0 is a front view, +90° the camera on the
//! body's left (+X) side, ±180° the back. Measuring in the body's frame makes it
//! independent of the labeller's world convention (an orbiting camera with an upright
//! body, or a fixed camera with the body's orientation in `global_orient`). The pelvis
//! offset from the model's origin (a few centimetres) is ignored.
//!
//! **Rebalancing.** Yaw is split into `bins` equal sectors, the first centred on the
//! front view; an image in a sector holding `n` images is drawn with weight `n^-strength`
//! (strength 1: every occupied sector equally often; 0: uniform). Each epoch draws as many
//! images as the dataset holds, with replacement. Without rebalancing an epoch is a
//! permutation.

use super::labels::Label;
use avatargen_body::rotation::axis_angle_to_matrix_f64;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// View yaw in radians, in (−π, π] (see the module documentation).
pub fn view_yaw(label: &Label) -> f32 {
    let c = label.camera;
    let centre = [c[3] as f64, c[7] as f64, c[11] as f64];
    let b = &label.body;
    let root = b.transl.map(|t| t as f64 * b.scale as f64);
    let d = [
        centre[0] - root[0],
        centre[1] - root[1],
        centre[2] - root[2],
    ];
    let r = axis_angle_to_matrix_f64(b.global_orient.map(|v| v as f64));
    // Rᵀ d: the direction in the body's axes.
    let local: [f64; 3] = std::array::from_fn(|k| (0..3).map(|i| r[i][k] * d[i]).sum());
    local[0].atan2(local[2]) as f32
}

/// Yaw-rebalanced sampling settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawRebalance {
    /// Equal yaw sectors, the first centred on the front view.
    pub bins: usize,
    /// Weight exponent: an image in a sector of `n` images has weight `n^-strength`.
    pub strength: f32,
}

impl Default for YawRebalance {
    fn default() -> Self {
        YawRebalance {
            bins: 8,
            strength: 1.0,
        }
    }
}

/// The sector of a yaw (radians) among `bins`, sector 0 centred on yaw 0.
pub fn yaw_bin(yaw: f32, bins: usize) -> usize {
    let width = std::f32::consts::TAU / bins as f32;
    ((yaw / width).round() as i64).rem_euclid(bins as i64) as usize
}

/// Sampling weight of each image (see the module documentation).
pub fn rebalance_weights(yaws: &[f32], rebalance: &YawRebalance) -> Vec<f64> {
    let bins = rebalance.bins.max(1);
    let mut counts = vec![0usize; bins];
    let sector: Vec<usize> = yaws.iter().map(|&y| yaw_bin(y, bins)).collect();
    for &s in &sector {
        counts[s] += 1;
    }
    sector
        .iter()
        .map(|&s| (counts[s] as f64).powf(-(rebalance.strength as f64)))
        .collect()
}

/// The infinite, seeded stream of (image index, flipped) items, epoch by epoch.
#[derive(Debug, Clone)]
pub struct Schedule {
    len: usize,
    seed: u64,
    flip: bool,
    /// Cumulative weights when rebalancing.
    cumulative: Option<Vec<f64>>,
}

impl Schedule {
    /// `weights` (one per image) switches to weighted draws with replacement.
    pub fn new(len: usize, seed: u64, flip: bool, weights: Option<Vec<f64>>) -> Schedule {
        let cumulative = weights.map(|w| {
            let mut total = 0.0;
            w.iter()
                .map(|x| {
                    total += x;
                    total
                })
                .collect()
        });
        Schedule {
            len,
            seed,
            flip,
            cumulative,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The items of `epoch`, `len` of them.
    pub fn epoch(&self, epoch: u64) -> Vec<(usize, bool)> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(epoch);
        let indices: Vec<usize> = match &self.cumulative {
            None => {
                let mut order: Vec<usize> = (0..self.len).collect();
                order.shuffle(&mut rng);
                order
            }
            Some(cumulative) => {
                let total = *cumulative.last().unwrap_or(&0.0);
                (0..self.len)
                    .map(|_| {
                        let x = rng.gen::<f64>() * total;
                        cumulative.partition_point(|&c| c <= x).min(self.len - 1)
                    })
                    .collect()
            }
        };
        indices
            .into_iter()
            .map(|i| (i, self.flip && rng.gen::<bool>()))
            .collect()
    }
}

/// Reads a [`Schedule`] at arbitrary positions, keeping the last epoch it built.
#[derive(Debug)]
pub struct ScheduleCursor {
    schedule: Schedule,
    cached: Option<(u64, Vec<(usize, bool)>)>,
}

impl ScheduleCursor {
    pub fn new(schedule: Schedule) -> Self {
        ScheduleCursor {
            schedule,
            cached: None,
        }
    }

    /// Item `position` of the infinite stream.
    pub fn item(&mut self, position: u64) -> (usize, bool) {
        let len = self.schedule.len as u64;
        let (epoch, offset) = (position / len, (position % len) as usize);
        if self.cached.as_ref().map(|c| c.0) != Some(epoch) {
            self.cached = Some((epoch, self.schedule.epoch(epoch)));
        }
        self.cached
            .as_ref()
            .map(|c| c.1[offset])
            .unwrap_or((0, false))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_body::BodyPose;
    use avatargen_geometry::camera::Camera;

    #[test]
    fn yaw_is_measured_in_the_body_frame() {
        for yaw_deg in [0.0f32, 45.0, 90.0, -120.0, 180.0] {
            let camera = Camera::orbit(yaw_deg.to_radians(), 0.1, 3.0, [0.0; 3], 20.0).unwrap();
            let label = Label::new(&camera, BodyPose::default());
            let got = view_yaw(&label).to_degrees();
            let diff = (got - yaw_deg + 540.0).rem_euclid(360.0) - 180.0;
            assert!(diff.abs() < 1e-3, "{yaw_deg} {got}");
            // Turning the body by the same yaw makes it a front view again.
            let mut turned = label.clone();
            turned.body.global_orient = [0.0, yaw_deg.to_radians(), 0.0];
            assert!(view_yaw(&turned).abs() < 1e-3);
        }
    }

    #[test]
    fn rebalancing_evens_out_sectors() {
        // 90 front views, 10 back views.
        let yaws: Vec<f32> = (0..100).map(|i| if i < 90 { 0.1 } else { 3.1 }).collect();
        let w = rebalance_weights(&yaws, &YawRebalance::default());
        let schedule = Schedule::new(100, 7, false, Some(w));
        let items: Vec<_> = (0..20).flat_map(|e| schedule.epoch(e)).collect();
        let back = items.iter().filter(|(i, _)| *i >= 90).count() as f64 / items.len() as f64;
        assert!((back - 0.5).abs() < 0.05, "{back}");
        // Same seed, same stream; a permutation without weights.
        let plain = Schedule::new(100, 7, true, None);
        assert_eq!(plain.epoch(3), plain.epoch(3));
        let mut order: Vec<usize> = plain.epoch(0).iter().map(|x| x.0).collect();
        order.sort();
        assert_eq!(order, (0..100).collect::<Vec<_>>());
    }
}
