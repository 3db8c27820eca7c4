//! `avatargen data synth`: a synthetic dataset of clothed people in the training format,
//! with the ground truth a metric needs.
//!
//! Each image is one person: a shape from the body's shape space (the default body's
//! phenotype map over gender, age, muscle, weight, height and proportions, plus a little
//! noise; plain N(0, 0.8²) coefficients for other models), a pose from
//! [`pose_sampler`] that passes the [`collision`] test, an outfit from [`garments`], a
//! fashion-photo camera from [`camera_sampler`], Lambert shading with an ambient term
//! under a light from the camera's side (or, with [`Lighting::Flat`], the garments' own
//! colours), on the dataset's constant background.
//!
//! # Layout of `--out DIR`
//!
//! ```text
//! DIR/dataset.json          labels, EG3D format, AG3D 111-float layout
//! DIR/images/00000000.png   RGB, R x R
//! DIR/masks/00000000.png    8-bit grey: person coverage (antialiased), 0 = background
//! DIR/depth/00000000.png    16-bit grey: camera-space z in millimetres, 0 = background
//! DIR/joints2d.json         {"joint_names": [24], "labels": [[image, [[x_px, y_px, depth_m] x 24]], ...]}
//! DIR/synth.json            settings and per-image attributes (pose kind, outfit, loose)
//! ```
//!
//! # One fixed label
//!
//! `--pose FILE` gives every image that body label (pose and shape), and `--camera
//! front` one frontal camera framed on the body alone: then only the clothes, hair and
//! light differ from image to image. Such a set is the reference for a generator's
//! diversity at a fixed label: the real data's own spread there.
//!
//! Pixel coordinates follow the camera convention (pixel (i, j) covers [i, i+1) x
//! [j, j+1)). The mask and depth cover the whole dressed person (garments and hair
//! included); `loose` in `synth.json` tells which images have geometry beyond the body.
//! Image `i` depends only on `(seed, i)`, not on the thread count or `count`.

pub mod camera_sampler;
pub mod collision;
pub mod garments;
pub mod pose_sampler;
pub mod rotation;

use super::labels::{write_dataset_json, Label};
use crate::io::atomic::{write_atomic, write_atomic_with};
use crate::io::images::{write_gray_png, write_png, RgbImage};
use anyhow::{bail, Context, Result};
use avatargen_body::phenotype::{phenotype_betas, Phenotype};
use avatargen_body::skeleton::JOINT_NAMES;
use avatargen_body::tensors::{tensor_to_points, tensor_to_vec_f32};
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use avatargen_geometry::camera::Camera;
use avatargen_geometry::raster::{rasterize, shade_lambert, LambertOptions, RasterOptions};
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::TriMesh;
use camera_sampler::{frame_camera, sample_view, ViewSpec};
use collision::CollisionModel;
use garments::{dress, sample_outfit, skin_points, BodyRegions, Outfit};
use indicatif::{ProgressBar, ProgressStyle};
use pose_sampler::{fallback_pose, normal, sample_pose, within_limits, PoseKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind};

/// Settings of [`synthesize`].
#[derive(Debug, Clone)]
pub struct SynthOptions {
    pub out: PathBuf,
    pub count: usize,
    pub resolution: usize,
    pub seed: u64,
    /// `default` or an SMPL-format `.npz`.
    pub model: String,
    /// The constant background, sRGB.
    pub background: [u8; 3],
    /// Fraction of people allowed loose garments and hair volume (skirts, dresses).
    pub loose_fraction: f32,
    /// Samples per pixel side.
    pub supersampling: usize,
    /// Write into a folder that already holds a dataset.
    pub overwrite: bool,
    pub progress: bool,
    /// Every image in this body label (pose and shape) instead of sampled ones.
    pub pose: Option<BodyPose>,
    pub camera: CameraChoice,
    pub lighting: Lighting,
}

/// How the people are lit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Lighting {
    /// Lambert shading under each person's light: the shade of a surface point depends
    /// on its posed normal, so on pose and camera.
    #[default]
    Lambert,
    /// Every surface point its own colour (albedo), whatever the pose, camera or light:
    /// what a colour field in canonical space, such as the generator's, can represent
    /// exactly. The same people, poses and cameras as `Lambert` for the same seed.
    Flat,
}

impl Lighting {
    const ALL: [Lighting; 2] = [Lighting::Lambert, Lighting::Flat];

    pub fn name(self) -> &'static str {
        match self {
            Lighting::Lambert => "lambert",
            Lighting::Flat => "flat",
        }
    }
}

impl std::str::FromStr for Lighting {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        parse_named(s, &Lighting::ALL, Lighting::name, "lighting")
    }
}

/// The one of `all` whose `name` is `s`; otherwise an error listing the names, as
/// "`s`: the WHAT is `a` or `b`".
fn parse_named<T: Copy>(
    s: &str,
    all: &[T],
    name: fn(T) -> &'static str,
    what: &str,
) -> std::result::Result<T, String> {
    all.iter().copied().find(|&v| name(v) == s).ok_or_else(|| {
        let names: Vec<String> = all.iter().map(|&v| format!("`{}`", name(v))).collect();
        format!("`{s}`: the {what} is {}", names.join(" or "))
    })
}

/// Where each image's camera comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CameraChoice {
    /// A fashion-photo view drawn per image ([`camera_sampler`]), framing the dressed
    /// person.
    #[default]
    Sampled,
    /// From the front, slightly above, framing the undressed posed body: with a fixed
    /// pose, one camera label for the whole set.
    Front,
}

impl CameraChoice {
    const ALL: [CameraChoice; 2] = [CameraChoice::Sampled, CameraChoice::Front];

    pub fn name(self) -> &'static str {
        match self {
            CameraChoice::Sampled => "sampled",
            CameraChoice::Front => "front",
        }
    }
}

impl std::str::FromStr for CameraChoice {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        parse_named(s, &CameraChoice::ALL, CameraChoice::name, "camera")
    }
}

/// The frontal view of [`CameraChoice::Front`]: a portrait lens, the body filling 80% of
/// the frame so loose garments stay inside it.
fn front_view() -> ViewSpec {
    ViewSpec {
        yaw: 0.0,
        pitch: 0.05,
        fov_degrees: 20.0,
        fill: 0.8,
        offset: [0.0, 0.0],
    }
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            out: PathBuf::from("synthetic"),
            count: 256,
            resolution: 128,
            seed: 0,
            model: "default".into(),
            background: [236, 236, 236],
            loose_fraction: 0.5,
            supersampling: 2,
            overwrite: false,
            progress: true,
            pose: None,
            camera: CameraChoice::Sampled,
            lighting: Lighting::Lambert,
        }
    }
}

/// What [`synthesize`] wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    pub out: PathBuf,
    pub images: usize,
    pub loose: usize,
    pub fallback_poses: usize,
    pub seconds: f64,
}

/// One synthetic person before rendering.
#[derive(Debug, Clone)]
pub struct Person {
    pub pose: BodyPose,
    pub pose_kind: PoseKind,
    pub outfit: Outfit,
    pub view: ViewSpec,
    /// Light direction in camera terms (right, up) and the ambient share.
    pub light: [f32; 3],
    /// A camera fixed in advance; `None`: [`frame_camera`] on the dressed person.
    pub camera: Option<Camera>,
}

/// One rendered image and its ground truth.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub image: RgbImage,
    /// Person coverage, 0..255.
    pub mask: Vec<u8>,
    /// Camera z in metres, 0 where empty.
    pub depth: Vec<f32>,
    pub label: Label,
    /// Pixel x, pixel y, depth of the 24 joints.
    pub joints2d: Vec<[f32; 3]>,
}

/// Pose draws per person before the fallback pose.
const POSE_ATTEMPTS: usize = 8;
/// People posed per batched forward pass.
const CHUNK: usize = 32;

/// Everything that does not change from image to image.
pub struct Synthesizer {
    model: BodyModel,
    regions: BodyRegions,
    collision: CollisionModel,
    seed: u64,
    loose_fraction: f32,
    pose: Option<BodyPose>,
    camera: CameraChoice,
    lighting: Lighting,
}

impl Synthesizer {
    pub fn new(model_name: &str, seed: u64, loose_fraction: f32) -> Result<Self> {
        let model = BodyModel::load_named(model_name)?;
        let rest = pose_batch(&model, &[BodyPose::default()]);
        let weights = model.weights_rows();
        let collision = CollisionModel::new(&rest[0].rest, &rest[0].rest_joints, &weights);
        let regions = BodyRegions::new(rest[0].rest.clone(), rest[0].rest_joints.clone(), weights);
        Ok(Synthesizer {
            model,
            regions,
            collision,
            seed,
            loose_fraction,
            pose: None,
            camera: CameraChoice::Sampled,
            lighting: Lighting::Lambert,
        })
    }

    /// Every person in `pose` (its shape included), seen by `camera`.
    pub fn with_label(mut self, pose: Option<BodyPose>, camera: CameraChoice) -> Self {
        self.pose = pose;
        self.camera = camera;
        self
    }

    /// Lights every person as `lighting` says (the people drawn do not change).
    pub fn with_lighting(mut self, lighting: Lighting) -> Self {
        self.lighting = lighting;
        self
    }

    pub fn model(&self) -> &BodyModel {
        &self.model
    }

    fn rng(&self, index: usize, stream: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(index as u64 * 4 + stream);
        rng
    }

    /// The people of images `indices`: appearance and camera from one random stream,
    /// poses redrawn from another until they pass the limits and the collision test (or
    /// the given label's pose and camera).
    pub fn people(&self, indices: &[usize]) -> Result<Vec<Person>> {
        let mut people: Vec<Person> = indices
            .iter()
            .map(|&i| {
                let mut rng = self.rng(i, 0);
                let betas = self.sample_betas(&mut rng);
                let loose_allowed = rng.gen::<f32>() < self.loose_fraction;
                let outfit = sample_outfit(&mut rng, loose_allowed);
                let view = sample_view(&mut rng);
                let light = [
                    rng.gen_range(-0.8..0.8),
                    rng.gen_range(0.3..1.0),
                    rng.gen_range(0.28..0.45),
                ];
                Person {
                    pose: BodyPose {
                        betas,
                        ..BodyPose::default()
                    },
                    pose_kind: PoseKind::Fallback,
                    outfit,
                    view,
                    light,
                    camera: None,
                }
            })
            .collect();
        if let Some(given) = &self.pose {
            for person in people.iter_mut() {
                person.pose = given.clone();
                person.pose_kind = PoseKind::Given;
            }
        } else {
            self.sample_poses(indices, &mut people);
        }
        if self.camera == CameraChoice::Front {
            // One body per forward pass: a batched pass may round differently at another
            // batch position or size, and the people of a fixed label must share its
            // camera to the last bit.
            for person in people.iter_mut() {
                let body = pose_batch(&self.model, std::slice::from_ref(&person.pose))
                    .into_iter()
                    .next()
                    .expect("one body per pose");
                person.view = front_view();
                person.camera = Some(frame_camera(&body.vertices, &person.view)?);
            }
        }
        Ok(people)
    }

    /// Poses redrawn until they pass the limits and the collision test, else the
    /// fallback pose.
    fn sample_poses(&self, indices: &[usize], people: &mut [Person]) {
        let mut pose_rngs: Vec<ChaCha8Rng> = indices.iter().map(|&i| self.rng(i, 1)).collect();
        let mut pending: Vec<usize> = (0..people.len()).collect();
        for _ in 0..POSE_ATTEMPTS {
            if pending.is_empty() {
                break;
            }
            let drawn: Vec<(BodyPose, PoseKind)> = pending
                .iter()
                .map(|&k| sample_pose(&mut pose_rngs[k], &people[k].pose.betas))
                .collect();
            let poses: Vec<BodyPose> = drawn.iter().map(|d| d.0.clone()).collect();
            let posed = pose_batch(&self.model, &poses);
            let mut still = Vec::new();
            for ((k, (pose, kind)), p) in pending.iter().zip(drawn).zip(&posed) {
                if within_limits(&pose) && !self.collision.collides(&p.vertices, &p.joints) {
                    people[*k].pose = pose;
                    people[*k].pose_kind = kind;
                } else {
                    still.push(*k);
                }
            }
            pending = still;
        }
        for k in pending {
            people[k].pose = fallback_pose(&people[k].pose.betas);
            people[k].pose_kind = PoseKind::Fallback;
        }
    }

    fn sample_betas(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let n = self.model.num_betas().min(10);
        let noise: Vec<f32> = (0..n).map(|_| normal(rng, 0.0, 0.3) as f32).collect();
        if self.model.phenotype_to_betas.is_some() {
            let mut p = [0.0f64; 6];
            for v in p.iter_mut() {
                *v = rng.gen_range(0.0..1.0);
            }
            // Adults from slim to heavy; extremes of weight and muscle are rarer.
            p[2] = 0.5 + (p[2] - 0.5) * 0.8;
            p[3] = 0.5 + (p[3] - 0.5) * 0.8;
            if let Ok(b) = phenotype_betas(&self.model, &Phenotype(p)) {
                return b
                    .iter()
                    .zip(noise.iter().chain(std::iter::repeat(&0.0)))
                    .map(|(b, n)| b + n)
                    .take(10)
                    .collect();
            }
        }
        (0..n).map(|_| normal(rng, 0.0, 0.8) as f32).collect()
    }

    /// Renders `people` at `resolution`² (bodies posed in one batch, images in parallel).
    pub fn render(
        &self,
        people: &[Person],
        resolution: usize,
        background: [u8; 3],
        supersampling: usize,
    ) -> Result<Vec<Rendered>> {
        let poses: Vec<BodyPose> = people.iter().map(|p| p.pose.clone()).collect();
        let posed = pose_batch(&self.model, &poses);
        // The model's tensors stay on this thread; workers get plain arrays.
        let (regions, faces) = (&self.regions, &self.model.faces[..]);
        let shot = Shot {
            resolution,
            background,
            supersampling,
            lighting: self.lighting,
        };
        people
            .par_iter()
            .zip(posed.par_iter())
            .map(|(person, body)| render_one(regions, faces, person, body, shot))
            .collect()
    }
}

/// How every image of a batch is rendered.
#[derive(Debug, Clone, Copy)]
struct Shot {
    resolution: usize,
    background: [u8; 3],
    supersampling: usize,
    lighting: Lighting,
}

fn render_one(
    regions: &BodyRegions,
    faces: &[[u32; 3]],
    person: &Person,
    body: &PosedArrays,
    shot: Shot,
) -> Result<Rendered> {
    let Shot {
        resolution,
        background,
        supersampling,
        lighting,
    } = shot;
    let dressed = dress(
        regions,
        &person.outfit,
        &body.rest,
        &body.rest_joints,
        faces,
    );
    let extra_posed = skin_points(
        &dressed.extra.rest,
        &dressed.extra.weights,
        &body.transforms,
    );
    let mut positions = body.vertices.clone();
    let offset = positions.len() as u32;
    positions.extend(extra_posed);
    let mut triangles = faces.to_vec();
    triangles.extend(
        dressed
            .extra
            .triangles
            .iter()
            .map(|t| t.map(|i| i + offset)),
    );
    let mut colours = dressed.colours;
    colours.extend(dressed.extra.colours);
    let mut mesh = TriMesh::new(positions, triangles)?;
    mesh.compute_normals();
    let camera = match person.camera {
        Some(camera) => camera,
        None => frame_camera(&mesh.positions, &person.view)?,
    };
    let light = light_direction(&camera, person.light);
    let (ambient, diffuse) = match lighting {
        Lighting::Lambert => (person.light[2], 1.0 - person.light[2] * 0.5),
        Lighting::Flat => (1.0, 0.0),
    };
    let options = LambertOptions {
        light_direction: light,
        ambient,
        diffuse,
        background,
        supersampling,
        srgb: true,
    };
    let r = resolution;
    let image = RgbImage::new(
        r,
        r,
        shade_lambert(&mesh, &colours, &camera, r, r, &options)?,
    )?;
    let raster = rasterize(
        &mesh,
        &camera,
        r,
        r,
        &RasterOptions {
            supersampling,
            ..RasterOptions::default()
        },
    )?;
    let mask = raster
        .coverage
        .iter()
        .map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let depth = raster
        .depth
        .iter()
        .map(|&d| if d.is_finite() { d } else { 0.0 })
        .collect();
    let joints2d = body
        .joints
        .iter()
        .map(|&j| {
            camera
                .project(j, r, r)
                .map_or([f32::NAN; 3], |(x, y, z)| [x, y, z])
        })
        .collect();
    Ok(Rendered {
        image,
        mask,
        depth,
        label: Label::new(&camera, person.pose.clone()),
        joints2d,
    })
}

/// World light direction from camera-relative terms: towards the camera, plus `right`
/// and `up` components.
fn light_direction(camera: &Camera, light: [f32; 3]) -> Vec3 {
    let r = camera.rotation();
    let right = [r[0][0], r[1][0], r[2][0]];
    let back = vec3::scale(camera.forward(), -1.0);
    let d = vec3::add(
        vec3::add(back, vec3::scale(right, light[0])),
        vec3::scale([0.0, 1.0, 0.0], light[1]),
    );
    vec3::normalize(d)
}

/// Plain arrays of one posed body.
pub struct PosedArrays {
    pub vertices: Vec<[f32; 3]>,
    pub joints: Vec<[f32; 3]>,
    pub transforms: Vec<[[f32; 4]; 4]>,
    /// Shaped rest (T-pose) vertices and joints.
    pub rest: Vec<[f32; 3]>,
    pub rest_joints: Vec<[f32; 3]>,
}

/// Poses a batch on the CPU and copies the results out of the tensors.
pub fn pose_batch(model: &BodyModel, poses: &[BodyPose]) -> Vec<PosedArrays> {
    let params = BodyParams::from_poses(poses, model.num_betas(), Device::Cpu, Kind::Float);
    let out = tch::no_grad(|| model.forward(&params));
    (0..poses.len() as i64)
        .map(|b| {
            let t = tensor_to_vec_f32(&out.transforms.get(b));
            PosedArrays {
                vertices: tensor_to_points(&out.vertices.get(b)),
                joints: tensor_to_points(&out.joints.get(b)),
                transforms: t
                    .chunks_exact(16)
                    .map(|m| std::array::from_fn(|r| std::array::from_fn(|c| m[4 * r + c])))
                    .collect(),
                rest: tensor_to_points(&out.rest_vertices.get(b)),
                rest_joints: tensor_to_points(&out.rest_joints.get(b)),
            }
        })
        .collect()
}

/// Writes a synthetic dataset (see the module documentation for the layout).
pub fn synthesize(options: &SynthOptions) -> Result<SynthSummary> {
    let start = Instant::now();
    if options.count == 0 {
        bail!("--count must be at least 1");
    }
    if !(16..=4096).contains(&options.resolution) {
        bail!(
            "--resolution {} must be within 16..=4096",
            options.resolution
        );
    }
    if !(0.0..=1.0).contains(&options.loose_fraction) {
        bail!(
            "the loose-garment fraction {} must be within [0, 1]",
            options.loose_fraction
        );
    }
    let out = &options.out;
    if out.join("dataset.json").exists() && !options.overwrite {
        bail!(
            "{} already holds a dataset (dataset.json); choose another --out or pass --overwrite",
            out.display()
        );
    }
    for sub in ["images", "masks", "depth"] {
        std::fs::create_dir_all(out.join(sub))
            .with_context(|| format!("cannot create {}", out.join(sub).display()))?;
    }
    let synth = Synthesizer::new(&options.model, options.seed, options.loose_fraction)?
        .with_label(options.pose.clone(), options.camera)
        .with_lighting(options.lighting);
    let bar = if options.progress {
        ProgressBar::new(options.count as u64).with_style(ProgressStyle::with_template(
            "synth {bar:40} {pos}/{len} [{elapsed} < {eta}]",
        )?)
    } else {
        ProgressBar::hidden()
    };
    let mut labels = Vec::with_capacity(options.count);
    let mut joints = Vec::with_capacity(options.count);
    let mut meta = Vec::with_capacity(options.count);
    let (mut loose, mut fallback) = (0, 0);
    let indices: Vec<usize> = (0..options.count).collect();
    for chunk in indices.chunks(CHUNK) {
        let people = synth.people(chunk)?;
        let rendered = synth.render(
            &people,
            options.resolution,
            options.background,
            options.supersampling,
        )?;
        let written: Vec<Result<()>> = chunk
            .par_iter()
            .zip(&rendered)
            .map(|(&i, r)| {
                let result = write_ground_truth(out, i, r);
                bar.inc(1);
                result
            })
            .collect();
        written.into_iter().collect::<Result<Vec<()>>>()?;
        for ((&i, person), r) in chunk.iter().zip(&people).zip(rendered) {
            let name = image_name(i);
            loose += person.outfit.loose() as usize;
            fallback += (person.pose_kind == PoseKind::Fallback) as usize;
            let mut attributes = person.outfit.describe();
            attributes["pose"] = person.pose_kind.name().into();
            attributes["yaw_degrees"] = person.view.yaw.to_degrees().into();
            attributes["fov_degrees"] = person.view.fov_degrees.into();
            meta.push(serde_json::json!([name, attributes]));
            joints.push(serde_json::json!([name, r.joints2d]));
            labels.push((name, r.label));
        }
    }
    bar.finish_and_clear();
    write_dataset_json(&out.join("dataset.json"), &labels)?;
    let joints_json = serde_json::json!({
        "joint_names": JOINT_NAMES,
        "units": "pixel x, pixel y (pixel (i, j) covers [i, i+1) x [j, j+1)), camera depth in metres",
        "labels": joints,
    });
    write_atomic(
        &out.join("joints2d.json"),
        serde_json::to_string(&joints_json)?.as_bytes(),
    )?;
    let synth_json = serde_json::json!({
        "generator": "avatargen data synth",
        "seed": options.seed,
        "count": options.count,
        "resolution": options.resolution,
        "model": options.model,
        "background": options.background,
        "loose_fraction": options.loose_fraction,
        "pose": options.pose.as_ref().map(BodyPose::to_json),
        "camera": options.camera.name(),
        "lighting": options.lighting.name(),
        "images": meta,
    });
    write_atomic(
        &out.join("synth.json"),
        serde_json::to_string_pretty(&synth_json)?.as_bytes(),
    )?;
    Ok(SynthSummary {
        out: out.clone(),
        images: options.count,
        loose,
        fallback_poses: fallback,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// `images/NNNNNNNN.png`.
pub fn image_name(index: usize) -> String {
    format!("images/{index:08}.png")
}

fn write_ground_truth(out: &Path, index: usize, r: &Rendered) -> Result<()> {
    let n = r.image.width;
    write_png(&out.join(image_name(index)), &r.image)?;
    write_gray_png(&out.join(format!("masks/{index:08}.png")), n, n, &r.mask)?;
    write_depth_png(&out.join(format!("depth/{index:08}.png")), n, &r.depth)
}

/// Writes depth (metres) as a 16-bit grey PNG in millimetres, 0 = nothing.
pub fn write_depth_png(path: &Path, side: usize, depth: &[f32]) -> Result<()> {
    let bytes: Vec<u8> = depth
        .iter()
        .flat_map(|&d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_be_bytes())
        .collect();
    write_atomic_with(path, |w| {
        let mut encoder = png::Encoder::new(w, side as u32, side as u32);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Sixteen);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&bytes)?;
        writer.finish()?;
        Ok(())
    })
    .with_context(|| format!("cannot write {}", path.display()))
}

/// Reads a depth PNG written by [`write_depth_png`] back to metres.
pub fn read_depth_png(path: &Path) -> Result<(usize, Vec<f32>)> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut buffer = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buffer)?;
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        bail!("{}: expected a 16-bit grey PNG", path.display());
    }
    let side = info.width as usize;
    let depth = buffer[..side * info.height as usize * 2]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]) as f32 / 1000.0)
        .collect();
    Ok((side, depth))
}
