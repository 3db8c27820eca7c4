//! The body and camera fit of `data label`: SMPLify (Bogo et al. 2016) on the chosen body
//! model, in tch, batched over images.
//!
//! Per image the unknowns are the root rotation, the 23 joint rotations, the shape and
//! the body's translation in the camera's frame; the camera's intrinsics are given (a
//! focal length guess from the field of view, the principal point at the image centre).
//! The objective, every term a mean so weights do not depend on the batch:
//!
//! - **2D joints**: Geman–McClure ρ(r) = r² σ² / (r² + σ²) of each mapped joint's
//!   reprojection error, in units of the person's size in the image (so σ means the same
//!   for a thumbnail and a 24-megapixel photo), weighted by the detector's visibility;
//! - **3D joints**: squared distance between the model's joints and BlazePose's metric
//!   ("world") landmarks, both taken relative to their hips' midpoint in the camera's axes:
//!   it fixes what one view cannot (how far a limb points toward the camera, which way the
//!   body faces), and it starts the root rotation (Kabsch on the torso);
//! - **silhouette**: the body's vertices must fall inside the person mask: the mean
//!   squared distance to the mask, read from its distance transform at each projected
//!   vertex (bilinear, so differentiable). One-sided on purpose: clothes and hair make the
//!   mask larger than the naked body;
//! - **shape prior** |β|² (the coefficients are unit-variance);
//! - **pose prior**: a diagonal Gaussian on the joint rotations about the rest pose, its
//!   spread hand-set per joint (stiff spine and neck, free shoulders, hips, knees and
//!   elbows). SMPLify's mixture of Gaussians was fitted to CMU mocap under a
//!   non-commercial licence, and no free pose prior ships in a package; this one only
//!   keeps joints that no keypoint constrains (spine, collars, hands, feet) near rest;
//! - **joint limits**: knees and elbows bend one way, SMPLify's rule (knee flexion is a
//!   positive rotation about x, the left elbow's a negative one about y, the right's a
//!   positive one): a squared penalty on the wrong sign.
//!
//! Staged as SMPLify: first the root rotation and translation on the torso joints (the
//! camera), then everything.

use super::camera_space::{CameraSpaceBody, PixelCamera};
use crate::keypoints::blazepose::{Landmarks, BODY_LANDMARKS};
use crate::keypoints::joint_map::{LandmarkSource, SMPL_FROM_BLAZEPOSE};
use anyhow::{ensure, Result};
use avatargen_body::kinematics::{apply_scale_translation, forward_kinematics, skin};
use avatargen_body::rotation::{axis_angle_to_matrix, matrix_to_axis_angle_f64};
use avatargen_body::skeleton::{NUM_BODY_JOINTS, NUM_JOINTS, PARENTS};
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::BodyModel;
use tch::{nn, nn::OptimizerConfig, Device, Kind, Tensor};

/// SMPL joint indices the fit refers to by name.
pub mod joint {
    pub const PELVIS: usize = 0;
    pub const LEFT_HIP: usize = 1;
    pub const RIGHT_HIP: usize = 2;
    pub const LEFT_KNEE: usize = 4;
    pub const RIGHT_KNEE: usize = 5;
    pub const HEAD: usize = 15;
    pub const LEFT_SHOULDER: usize = 16;
    pub const RIGHT_SHOULDER: usize = 17;
    pub const LEFT_ELBOW: usize = 18;
    pub const RIGHT_ELBOW: usize = 19;
}

/// The torso joints the first stage (and the root's starting rotation) uses.
const TORSO: [usize; 4] = [
    joint::LEFT_HIP,
    joint::RIGHT_HIP,
    joint::LEFT_SHOULDER,
    joint::RIGHT_SHOULDER,
];

/// Side of the square distance transform of the mask, cells.
pub const MASK_FIELD_SIZE: usize = 96;
/// Vertices the silhouette term samples (evenly spaced indices).
const SILHOUETTE_VERTICES: i64 = 1500;

/// The squared distance transform of a person mask over a square of the image, in units
/// of the square's side: 0 inside the mask.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskField {
    /// Top-left corner and side of the square, image pixels.
    pub x0: f32,
    pub y0: f32,
    pub side: f32,
    /// `MASK_FIELD_SIZE`² values, row-major.
    pub squared_distance: Vec<f32>,
}

impl MaskField {
    /// The field of a probability mask (`width` × `height`, row-major) over the square
    /// `(x0, y0, side)`; a cell is inside where the mask, sampled at its centre, is > 0.5.
    pub fn from_mask(
        mask: &[f32],
        width: usize,
        height: usize,
        x0: f32,
        y0: f32,
        side: f32,
    ) -> Result<MaskField> {
        ensure!(
            mask.len() == width * height && width > 0 && height > 0,
            "a {width}x{height} mask needs {} values, got {}",
            width * height,
            mask.len()
        );
        ensure!(side > 0.0 && side.is_finite(), "mask square side {side}");
        let n = MASK_FIELD_SIZE;
        let cell = side / n as f32;
        let inside: Vec<bool> = (0..n * n)
            .map(|k| {
                let (i, j) = (k % n, k / n);
                let x = x0 + (i as f32 + 0.5) * cell;
                let y = y0 + (j as f32 + 0.5) * cell;
                if x < 0.0 || y < 0.0 || x >= width as f32 || y >= height as f32 {
                    return false;
                }
                mask[y as usize * width + x as usize] > 0.5
            })
            .collect();
        let mut squared_distance = squared_distance_transform(&inside, n, n);
        let unit = 1.0 / (n as f32 * n as f32);
        for d in &mut squared_distance {
            *d *= unit;
        }
        Ok(MaskField {
            x0,
            y0,
            side,
            squared_distance,
        })
    }
}

/// Exact squared Euclidean distance (in cells) from each cell to the nearest `true` cell,
/// by Felzenszwalb and Huttenlocher's separable lower-envelope algorithm. Values are
/// capped at the grid's squared diagonal, which is also what an empty mask gives, so the
/// term stays finite.
pub fn squared_distance_transform(inside: &[bool], width: usize, height: usize) -> Vec<f32> {
    let cap = (width * width + height * height) as f32;
    let mut grid: Vec<f32> = inside.iter().map(|&b| if b { 0.0 } else { cap }).collect();
    let mut line = Vec::new();
    for y in 0..height {
        line.clear();
        line.extend_from_slice(&grid[y * width..(y + 1) * width]);
        let out = distance_1d(&line);
        grid[y * width..(y + 1) * width].copy_from_slice(&out);
    }
    for x in 0..width {
        line.clear();
        line.extend((0..height).map(|y| grid[y * width + x]));
        let out = distance_1d(&line);
        for (y, v) in out.into_iter().enumerate() {
            grid[y * width + x] = v.min(cap);
        }
    }
    grid
}

/// min over q of (p − q)² + f(q), for every p (the 1D pass of the transform).
fn distance_1d(f: &[f32]) -> Vec<f32> {
    let n = f.len();
    let mut v = vec![0usize; n];
    let mut z = vec![0f32; n + 1];
    let mut k = 0usize;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q - p) as f32);
            if s <= z[k] && k > 0 {
                k -= 1;
            } else {
                if s <= z[k] {
                    // k == 0 and the new parabola is lower everywhere: replace it.
                    v[0] = q;
                    z[1] = f32::INFINITY;
                    break;
                }
                k += 1;
                v[k] = q;
                z[k] = s;
                z[k + 1] = f32::INFINITY;
                break;
            }
        }
    }
    let mut out = vec![0f32; n];
    let mut k = 0;
    for (p, o) in out.iter_mut().enumerate() {
        while z[k + 1] < p as f32 {
            k += 1;
        }
        let q = v[k];
        let d = p as f32 - q as f32;
        *o = d * d + f[q];
    }
    out
}

/// What one image tells the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitTargets {
    /// Detected SMPL joints, image pixels.
    pub joints_2d: [[f32; 2]; NUM_JOINTS],
    /// Their weights (0 for joints with no detection).
    pub weights_2d: [f32; NUM_JOINTS],
    /// Metric joints relative to the hips' midpoint, camera axes, metres.
    pub joints_3d: [[f32; 3]; NUM_JOINTS],
    pub weights_3d: [f32; NUM_JOINTS],
    /// The person's size in the image (its joints' larger extent), pixels: the unit of
    /// the 2D term.
    pub size_px: f32,
    pub mask: Option<MaskField>,
    pub camera: PixelCamera,
}

/// How much a correspondence is trusted: hips and head are offset from SMPL's joints by a
/// few centimetres (`keypoints::joint_map`), so they count half.
fn correspondence_weight(smpl_joint: usize) -> f32 {
    match smpl_joint {
        joint::LEFT_HIP | joint::RIGHT_HIP | joint::HEAD => 0.5,
        _ => 1.0,
    }
}

/// Below this visibility a landmark is hidden: no 2D term, a reduced 3D one.
pub const MIN_VISIBILITY: f32 = 0.5;
/// The 3D weight of a hidden joint, relative to a visible one's.
const HIDDEN_3D_WEIGHT: f32 = 0.3;

impl FitTargets {
    /// Targets from BlazePose's landmarks (image pixels) and world landmarks (metres,
    /// origin between the hips, x right, y down, z away from the camera: the camera's
    /// axes).
    pub fn from_landmarks(
        landmarks: &Landmarks,
        world: &[[f32; 3]; BODY_LANDMARKS],
        mask: Option<MaskField>,
        camera: PixelCamera,
    ) -> FitTargets {
        let mut t = FitTargets {
            joints_2d: [[0.0; 2]; NUM_JOINTS],
            weights_2d: [0.0; NUM_JOINTS],
            joints_3d: [[0.0; 3]; NUM_JOINTS],
            weights_3d: [0.0; NUM_JOINTS],
            size_px: 1.0,
            mask,
            camera,
        };
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for entry in SMPL_FROM_BLAZEPOSE {
            let ids: Vec<usize> = match entry.source {
                LandmarkSource::One(a) => vec![a],
                LandmarkSource::Midpoint(a, b) => vec![a, b],
            };
            let n = ids.len() as f32;
            let points = ids.iter().map(|&i| landmarks.points[i]);
            let visibility = points.clone().map(|p| p.visibility).fold(1.0, f32::min);
            let j = entry.smpl_joint;
            t.joints_2d[j] = [
                points.clone().map(|p| p.x).sum::<f32>() / n,
                points.clone().map(|p| p.y).sum::<f32>() / n,
            ];
            t.joints_3d[j] =
                std::array::from_fn(|c| ids.iter().map(|&i| world[i][c]).sum::<f32>() / n);
            // A joint hidden behind the body (the far arm of a side view) still has
            // BlazePose's estimate, from the whole figure: too rough for its pixel, good
            // enough for where the limb points, so it keeps a share of the 3D term only.
            let w = correspondence_weight(j);
            for c in 0..2 {
                lo[c] = lo[c].min(t.joints_2d[j][c]);
                hi[c] = hi[c].max(t.joints_2d[j][c]);
            }
            if visibility >= MIN_VISIBILITY {
                t.weights_2d[j] = visibility * w;
                t.weights_3d[j] = visibility * w;
            } else {
                t.weights_3d[j] = HIDDEN_3D_WEIGHT * w;
            }
        }
        if lo[0].is_finite() {
            t.size_px = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
        }
        t
    }

    fn hip_mid_3d(&self) -> [f32; 3] {
        std::array::from_fn(|c| {
            0.5 * (self.joints_3d[joint::LEFT_HIP][c] + self.joints_3d[joint::RIGHT_HIP][c])
        })
    }
}

/// Weights and schedule of the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Adam steps of the camera stage and of the full stage.
    pub camera_steps: usize,
    pub full_steps: usize,
    pub learning_rate: f64,
    /// Geman–McClure scale, in units of the person's size.
    pub sigma: f64,
    pub joints_2d: f64,
    pub joints_3d: f64,
    pub silhouette: f64,
    pub shape_prior: f64,
    pub pose_prior: f64,
    pub joint_limits: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            camera_steps: 60,
            full_steps: 160,
            learning_rate: 0.03,
            sigma: 0.1,
            joints_2d: 1.0,
            joints_3d: 3.0,
            silhouette: 0.2,
            shape_prior: 2e-4,
            pose_prior: 2e-4,
            joint_limits: 1.0,
        }
    }
}

/// One image's fitted body and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub body: CameraSpaceBody,
    /// Mean reprojection error of the visible mapped joints, pixels.
    pub reprojection_px: f32,
    /// The same over the person's size (what the poor-fit filter thresholds).
    pub reprojection_relative: f32,
    /// Mean distance to BlazePose's metric joints, metres.
    pub joints_3d_m: f32,
}

/// Spread (radians) of the pose prior per SMPL joint (index 1..23 of the skeleton).
fn pose_prior_spread(joint: usize) -> f32 {
    match joint {
        3 | 6 | 9 => 0.25,      // spine
        12 | 15 => 0.35,        // neck, head
        13 | 14 => 0.25,        // collars
        7 | 8 | 10 | 11 => 0.4, // ankles, feet
        20..=23 => 0.5,         // wrists, hands
        _ => 1.2,               // hips, knees, shoulders, elbows
    }
}

/// Starting joint rotations: arms lowered 50° from the T-pose toward the sides (photos
/// rarely show a T-pose), everything else at rest.
fn starting_body_pose() -> [f32; NUM_BODY_JOINTS * 3] {
    let mut pose = [0.0f32; NUM_BODY_JOINTS * 3];
    let lower = 50f32.to_radians();
    // Joint j's rotation is at (j − 1) · 3; z component + 2.
    pose[(joint::LEFT_SHOULDER - 1) * 3 + 2] = -lower;
    pose[(joint::RIGHT_SHOULDER - 1) * 3 + 2] = lower;
    pose
}

/// Rotation (row-major) that best takes the `model` points onto the `target` points (both
/// centred by their weighted means), Kabsch's SVD solution; `None` when the points do not
/// fix it (fewer than three useful ones).
pub fn kabsch(model: &[[f64; 3]], target: &[[f64; 3]], weights: &[f64]) -> Option<[[f64; 3]; 3]> {
    let total: f64 = weights.iter().sum();
    if weights.iter().filter(|&&w| w > 0.0).count() < 3 || total <= 0.0 {
        return None;
    }
    let mean = |p: &[[f64; 3]]| -> [f64; 3] {
        std::array::from_fn(|c| p.iter().zip(weights).map(|(q, w)| q[c] * w).sum::<f64>() / total)
    };
    let (mm, mt) = (mean(model), mean(target));
    // H = Σ w (m − m̄)(t − t̄)ᵀ; R = V diag(1, 1, det) Uᵀ.
    let mut h = [0.0f64; 9];
    for ((m, t), w) in model.iter().zip(target).zip(weights) {
        for a in 0..3 {
            for b in 0..3 {
                h[a * 3 + b] += w * (m[a] - mm[a]) * (t[b] - mt[b]);
            }
        }
    }
    let h = Tensor::from_slice(&h).view([3, 3]);
    let (u, _s, v) = h.svd(true, true);
    let det = (v.matmul(&u.transpose(0, 1))).det().double_value(&[]);
    let d = Tensor::from_slice(&[1.0f64, 1.0, det.signum()]).diag(0);
    let r = v.matmul(&d).matmul(&u.transpose(0, 1));
    let values: Vec<f64> = Vec::<f64>::try_from(r.reshape([9])).ok()?;
    if values.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(std::array::from_fn(|a| {
        std::array::from_fn(|b| values[a * 3 + b])
    }))
}

/// The body's joints for a batch of parameters (B, 24, 3), and the skinned vertices of
/// `vertex_subset` when given: SMPL's forward pass without the vertices the fit does not
/// look at.
struct Posed {
    joints: Tensor,
    vertices: Option<Tensor>,
}

fn pose_batch(
    model: &BodyModel,
    global_orient: &Tensor,
    body_pose: &Tensor,
    betas: &Tensor,
    transl: &Tensor,
    vertex_subset: Option<&Tensor>,
) -> Posed {
    let batch = global_orient.size()[0];
    let shaped = model.shaped_vertices(betas);
    let rest_joints = model.rest_joints(betas, &shaped);
    let axis_angles = Tensor::cat(
        &[
            global_orient.unsqueeze(1),
            body_pose.view([batch, NUM_BODY_JOINTS as i64, 3]),
        ],
        1,
    );
    let rotations = axis_angle_to_matrix(&axis_angles);
    let (global, relative) = forward_kinematics(&rotations, &rest_joints, &PARENTS);
    let joints = global.narrow(-2, 0, 3).select(-1, 3) + transl.unsqueeze(1);
    let vertices = vertex_subset.map(|idx| {
        let one = Tensor::ones([batch, 1], (global_orient.kind(), global_orient.device()));
        let transforms = apply_scale_translation(&relative, &one, transl);
        let rest = shaped.index_select(1, idx);
        let weights = model.weights.index_select(0, idx);
        skin(&rest, &weights, &transforms)
    });
    Posed { joints, vertices }
}

/// Points (B, N, 3) about their centroid weighted by (B, N): BlazePose's metric origin
/// (between its hip landmarks) is not SMPL's, so neither set's own origin is used.
fn centred(points: &Tensor, weights: &Tensor) -> Tensor {
    let w = weights.unsqueeze(-1);
    let mean = (points * &w).sum_dim_intlist(1, true, Kind::Float)
        / w.sum_dim_intlist(1, true, Kind::Float).clamp_min(1e-6);
    points - mean
}

/// Pixel positions (B, N, 2) of camera-space points (B, N, 3); `intrinsics` (B, 4) holds
/// fx, fy, cx, cy. Depth is clamped at 1 cm so a body behind the camera stays finite.
fn project(points: &Tensor, intrinsics: &Tensor) -> Tensor {
    let z = points.select(-1, 2).clamp_min(0.01);
    let x = points.select(-1, 0) / &z;
    let y = points.select(-1, 1) / &z;
    let k = |i: i64| intrinsics.select(1, i).unsqueeze(1);
    Tensor::stack(&[x * k(0) + k(2), y * k(1) + k(3)], -1)
}

/// Fits a body to each image's targets (see the module documentation). `progress` is
/// called after every step with the steps done and the total.
pub fn fit_bodies(
    model: &BodyModel,
    targets: &[FitTargets],
    options: &FitOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<Fit>> {
    if targets.is_empty() {
        return Ok(Vec::new());
    }
    let b = targets.len() as i64;
    let device = Device::Cpu;
    let float = |v: Vec<f32>, shape: &[i64]| Tensor::from_slice(&v).view(shape).to_device(device);
    let flat2 =
        |f: &dyn Fn(&FitTargets) -> Vec<f32>| -> Vec<f32> { targets.iter().flat_map(f).collect() };
    let j2d = float(
        flat2(&|t| t.joints_2d.iter().flatten().copied().collect()),
        &[b, 24, 2],
    );
    let w2d = float(flat2(&|t| t.weights_2d.to_vec()), &[b, 24]);
    let j3d = float(
        flat2(&|t| t.joints_3d.iter().flatten().copied().collect()),
        &[b, 24, 3],
    );
    let w3d = float(flat2(&|t| t.weights_3d.to_vec()), &[b, 24]);
    let j3d_centred = centred(&j3d, &w3d);
    let size = float(flat2(&|t| vec![t.size_px]), &[b, 1]);
    let intrinsics = float(
        flat2(&|t| {
            let c = &t.camera;
            vec![c.fx as f32, c.fy as f32, c.cx as f32, c.cy as f32]
        }),
        &[b, 4],
    );
    let torso_mask = {
        let mut m = vec![0.0f32; 24];
        for j in TORSO {
            m[j] = 1.0;
        }
        float(m, &[1, 24])
    };

    // Silhouette: per image a field (or none), sampled by grid_sample.
    let has_mask: Vec<f32> = targets
        .iter()
        .map(|t| t.mask.is_some() as i32 as f32)
        .collect();
    let any_mask = has_mask.iter().any(|&m| m > 0.0) && options.silhouette > 0.0;
    let n = MASK_FIELD_SIZE as i64;
    let fields = float(
        flat2(&|t| match &t.mask {
            Some(m) => m.squared_distance.clone(),
            None => vec![0.0; MASK_FIELD_SIZE * MASK_FIELD_SIZE],
        }),
        &[b, 1, n, n],
    );
    let field_boxes = float(
        flat2(&|t| match &t.mask {
            Some(m) => vec![m.x0, m.y0, m.side],
            None => vec![0.0, 0.0, 1.0],
        }),
        &[b, 3],
    );
    let has_mask = float(has_mask, &[b]);
    let num_vertices = model.num_vertices() as i64;
    let subset = Tensor::linspace(
        0.0,
        (num_vertices - 1) as f64,
        SILHOUETTE_VERTICES.min(num_vertices),
        (Kind::Float, device),
    )
    .round()
    .to_kind(Kind::Int64);

    // Starting values: rest shape, lowered arms, the root turned onto BlazePose's torso
    // and moved to the depth at which the torso has its detected size.
    let zero_betas = Tensor::zeros([1, model.num_betas() as i64], (Kind::Float, device));
    let rest = {
        let shaped = model.shaped_vertices(&zero_betas);
        model.rest_joints(&zero_betas, &shaped).squeeze_dim(0)
    };
    let rest: Vec<[f64; 3]> = (0..24)
        .map(|j| std::array::from_fn(|c| rest.double_value(&[j, c as i64])))
        .collect();
    let mut orient0 = Vec::with_capacity(targets.len() * 3);
    let mut transl0 = Vec::with_capacity(targets.len() * 3);
    for t in targets {
        let r = start_rotation(&rest, t);
        let aa = matrix_to_axis_angle_f64(r);
        orient0.extend(aa.map(|v| v as f32));
        transl0.extend(start_translation(&rest, t, r).map(|v| v as f32));
    }
    let start_pose = starting_body_pose();

    let vs = nn::VarStore::new(device);
    let root = vs.root();
    let global_orient = root.var_copy("global_orient", &float(orient0, &[b, 3]));
    let transl = root.var_copy("transl", &float(transl0, &[b, 3]));
    let body_pose = root.var_copy(
        "body_pose",
        &Tensor::from_slice(&start_pose).view([1, -1]).repeat([b, 1]),
    );
    let betas = root.var_copy(
        "betas",
        &Tensor::zeros([b, model.num_betas() as i64], (Kind::Float, device)),
    );
    let spread = float(
        (1..NUM_JOINTS)
            .flat_map(|j| [pose_prior_spread(j); 3])
            .collect(),
        &[1, (NUM_BODY_JOINTS * 3) as i64],
    );
    let sigma2 = options.sigma * options.sigma;

    let loss_terms = |camera_stage: bool, posed: &Posed| -> Tensor {
        // 2D: Geman–McClure of the relative reprojection error.
        let pixels = project(&posed.joints, &intrinsics);
        let r2 = (pixels - &j2d)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            / size.square();
        let rho = &r2 * sigma2 / (&r2 + sigma2) / sigma2;
        let w2 = if camera_stage {
            &w2d * &torso_mask
        } else {
            w2d.shallow_clone()
        };
        let term_2d = (rho * &w2).sum(Kind::Float) / w2.sum(Kind::Float).clamp_min(1e-6);
        // 3D: both sets of joints about their own weighted centroid.
        let d3 = (centred(&posed.joints, &w3d) - &j3d_centred)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let term_3d = (d3 * &w3d).sum(Kind::Float) / w3d.sum(Kind::Float).clamp_min(1e-6);
        let mut loss = term_2d * options.joints_2d + term_3d * options.joints_3d;
        // The body must stay in front of the camera.
        loss += (Tensor::from(0.3f32) - transl.select(1, 2))
            .relu()
            .square()
            .mean(Kind::Float)
            * 10.0;
        if !camera_stage {
            loss += betas.square().mean(Kind::Float) * options.shape_prior * 10.0;
            loss += (&body_pose / &spread).square().mean(Kind::Float) * options.pose_prior * 69.0;
            let limit = |j: usize, axis: i64, sign: f64| -> Tensor {
                (body_pose.select(1, ((j - 1) * 3) as i64 + axis) * (-sign))
                    .relu()
                    .square()
            };
            let limits = limit(joint::LEFT_KNEE, 0, 1.0)
                + limit(joint::RIGHT_KNEE, 0, 1.0)
                + limit(joint::LEFT_ELBOW, 1, -1.0)
                + limit(joint::RIGHT_ELBOW, 1, 1.0);
            loss += limits.mean(Kind::Float) * options.joint_limits;
            if let Some(vertices) = &posed.vertices {
                // Projected vertices into the field's [−1, 1] grid coordinates.
                let px = project(vertices, &intrinsics);
                let corner = field_boxes.narrow(1, 0, 2).unsqueeze(1);
                let side = field_boxes.narrow(1, 2, 1).unsqueeze(1);
                let grid = ((px - corner) / side * 2.0 - 1.0).unsqueeze(1);
                let sampled = fields
                    .grid_sampler(&grid, 0, 1, false)
                    .squeeze_dim(1)
                    .squeeze_dim(1);
                let per_image = sampled.mean_dim(-1, false, Kind::Float);
                let term = (per_image * &has_mask).sum(Kind::Float)
                    / has_mask.sum(Kind::Float).clamp_min(1.0);
                loss += term * options.silhouette;
            }
        }
        loss
    };

    let total = options.camera_steps + options.full_steps;
    let mut done = 0;
    {
        // Stage 1: the camera (root rotation and translation), torso joints.
        let mut adam = nn::Adam::default().build(&vs, options.learning_rate)?;
        for _ in 0..options.camera_steps {
            let posed = pose_batch(
                model,
                &global_orient,
                &body_pose.detach(),
                &betas.detach(),
                &transl,
                None,
            );
            let loss = loss_terms(true, &posed);
            adam.backward_step(&loss);
            done += 1;
            progress(done, total);
        }
    }
    {
        let mut adam = nn::Adam::default().build(&vs, options.learning_rate)?;
        for step in 0..options.full_steps {
            let with_silhouette = any_mask && step >= options.full_steps / 2;
            let posed = pose_batch(
                model,
                &global_orient,
                &body_pose,
                &betas,
                &transl,
                with_silhouette.then_some(&subset),
            );
            let loss = loss_terms(false, &posed);
            adam.backward_step(&loss);
            done += 1;
            progress(done, total);
        }
    }

    // Read back.
    tch::no_grad(|| -> Result<Vec<Fit>> {
        let posed = pose_batch(model, &global_orient, &body_pose, &betas, &transl, None);
        let pixels = project(&posed.joints, &intrinsics);
        let err = (pixels - &j2d)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .sqrt();
        let err3 = (centred(&posed.joints, &w3d) - &j3d_centred)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .sqrt();
        let rows = tensor_to_vec_f32;
        let (orient, pose, shape, tr) = (
            rows(&global_orient),
            rows(&body_pose),
            rows(&betas),
            rows(&transl),
        );
        let (err, err3) = (rows(&err), rows(&err3));
        let nb = model.num_betas();
        let mut fits = Vec::with_capacity(targets.len());
        for (i, t) in targets.iter().enumerate() {
            let mean = |e: &[f32], w: &[f32; NUM_JOINTS]| -> f32 {
                let (mut s, mut n) = (0.0, 0.0);
                for j in 0..NUM_JOINTS {
                    if w[j] > 0.0 {
                        s += e[i * NUM_JOINTS + j];
                        n += 1.0;
                    }
                }
                if n > 0.0 {
                    s / n
                } else {
                    f32::NAN
                }
            };
            let reprojection_px = mean(&err, &t.weights_2d);
            let aa: [f64; 3] = std::array::from_fn(|c| orient[i * 3 + c] as f64);
            ensure!(
                aa.iter().all(|v| v.is_finite()) && reprojection_px.is_finite(),
                "the fit of image {i} did not converge (non-finite parameters)"
            );
            fits.push(Fit {
                body: CameraSpaceBody {
                    global_orient: aa,
                    body_pose: pose[i * 69..(i + 1) * 69].to_vec(),
                    betas: shape[i * nb..(i + 1) * nb].to_vec(),
                    transl: std::array::from_fn(|c| tr[i * 3 + c] as f64),
                    scale: 1.0,
                    camera: t.camera,
                },
                reprojection_px,
                reprojection_relative: reprojection_px / t.size_px,
                joints_3d_m: mean(&err3, &t.weights_3d),
            });
        }
        Ok(fits)
    })
}

/// The root rotation that turns the rest torso onto BlazePose's metric torso; facing the
/// camera upright (a half turn about x) when the torso is not seen well enough.
fn start_rotation(rest: &[[f64; 3]], t: &FitTargets) -> [[f64; 3]; 3] {
    let facing_camera = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    let ids = [
        joint::LEFT_HIP,
        joint::RIGHT_HIP,
        joint::LEFT_SHOULDER,
        joint::RIGHT_SHOULDER,
        joint::HEAD,
    ];
    let model: Vec<[f64; 3]> = ids.iter().map(|&j| rest[j]).collect();
    let target: Vec<[f64; 3]> = ids
        .iter()
        .map(|&j| t.joints_3d[j].map(|v| v as f64))
        .collect();
    let weights: Vec<f64> = ids.iter().map(|&j| t.weights_3d[j] as f64).collect();
    let needed = TORSO.iter().all(|&j| t.weights_3d[j] > 0.0);
    match kabsch(&model, &target, &weights) {
        Some(r) if needed => r,
        _ => facing_camera,
    }
}

/// The translation that puts the rotated rest body's hips' midpoint on the detected one,
/// at the depth where the detected torso (metric from BlazePose, in pixels from the 2D
/// joints) has the size it has in the image.
fn start_translation(rest: &[[f64; 3]], t: &FitTargets, r: [[f64; 3]; 3]) -> [f64; 3] {
    let mid2 = |a: [f32; 2], b: [f32; 2]| [(a[0] + b[0]) as f64 / 2.0, (a[1] + b[1]) as f64 / 2.0];
    let hips = mid2(t.joints_2d[joint::LEFT_HIP], t.joints_2d[joint::RIGHT_HIP]);
    let shoulders = mid2(
        t.joints_2d[joint::LEFT_SHOULDER],
        t.joints_2d[joint::RIGHT_SHOULDER],
    );
    let torso_px = ((hips[0] - shoulders[0]).powi(2) + (hips[1] - shoulders[1]).powi(2)).sqrt();
    let hip3 = t.hip_mid_3d();
    let sh3: [f32; 3] = std::array::from_fn(|c| {
        0.5 * (t.joints_3d[joint::LEFT_SHOULDER][c] + t.joints_3d[joint::RIGHT_SHOULDER][c])
    });
    let torso_m = (0..3)
        .map(|c| ((sh3[c] - hip3[c]) as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    let torso_m = if torso_m > 0.2 && torso_m < 1.0 {
        torso_m
    } else {
        0.5
    };
    let depth = if torso_px > 1.0 {
        t.camera.fy * torso_m / torso_px
    } else {
        3.0
    };
    let c = &t.camera;
    let target = [
        (hips[0] - c.cx) / c.fx * depth,
        (hips[1] - c.cy) / c.fy * depth,
        depth,
    ];
    // Camera-space hip midpoint = R (h − j₀) + j₀ + t for the rest hips' midpoint h.
    let j0 = rest[joint::PELVIS];
    let h: [f64; 3] =
        std::array::from_fn(|k| 0.5 * (rest[joint::LEFT_HIP][k] + rest[joint::RIGHT_HIP][k]));
    std::array::from_fn(|i| {
        let rh: f64 = (0..3).map(|k| r[i][k] * (h[k] - j0[k])).sum();
        target[i] - rh - j0[i]
    })
}
