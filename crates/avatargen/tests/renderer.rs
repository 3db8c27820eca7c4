//! The renderer against the rasteriser: with Δx̄ = 0 and Δd = 0 the field is the posed
//! body alone, so the rendered mask and depth must match the body's silhouette and depth.

use avatargen::config::Config;
use avatargen::model::{BodyContext, FieldBatch, NeuralField, PosedBodies};
use avatargen::rendering::{render, RenderOptions, RenderSwitches, Rendered};
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::camera::Camera;
use avatargen_geometry::raster::{rasterize, RasterOptions};
use tch::{nn, Device, Kind, Tensor};

struct Scene {
    field: NeuralField,
    context: BodyContext,
    bodies: PosedBodies,
    planes: Tensor,
    w: Tensor,
    body: Tensor,
    camera: Camera,
    _vs: nn::VarStore,
}

fn scene(config: &Config) -> Scene {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let mut field = NeuralField::new(vs.root(), config);
    field.sdf.zero_output();
    let context = BodyContext::new(BodyModel::load_named("default").unwrap()).unwrap();
    let pose = avatargen_body::assets::asset_pose("walk").unwrap();
    let pose = BodyPose {
        transl: [0.1, 0.0, -0.2],
        ..pose
    };
    let body = Tensor::from_slice(&pose.to_vector()).view([1, -1]);
    let bodies = PosedBodies::new(&context, &body).unwrap();
    let g = &config.generator;
    let planes = Tensor::randn(
        [
            1,
            3,
            g.triplane_channels as i64,
            g.triplane_resolution as i64,
            g.triplane_resolution as i64,
        ],
        (Kind::Float, Device::Cpu),
    ) * 0.5;
    let w = Tensor::randn([1, g.w_dim as i64], (Kind::Float, Device::Cpu));
    // A fashion-photo framing: the body's height fills about 90% of the frame.
    let (lo, hi) = bodies.bounds[0];
    let centre = [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ];
    let fov = 20.0f32;
    let distance = 0.55 * (hi[1] - lo[1]) / (0.5 * fov.to_radians()).tan();
    let camera = Camera::orbit(0.6, 0.05, distance, centre, fov).unwrap();
    Scene {
        field,
        context,
        bodies,
        planes,
        w,
        body,
        camera,
        _vs: vs,
    }
}

fn draw(s: &Scene, resolution: i64, cull: bool) -> Rendered {
    let label = Tensor::from_slice(&s.camera.to_label()).view([1, 25]);
    let options = RenderOptions {
        resolution,
        jitter: false,
        sample_data: false,
        ray_chunk: 1 << 20,
        switches: RenderSwitches {
            cull,
            body_guided_bounds: true,
            geometry: None,
        },
    };
    let batch = FieldBatch {
        field: &s.field,
        context: &s.context,
        bodies: &s.bodies,
        planes: &s.planes,
        w: &s.w,
        body_vectors: &s.body,
    };
    tch::no_grad(|| render(&batch, &label, &options)).unwrap()
}

#[test]
fn body_only_field_renders_the_posed_body_silhouette_and_depth() {
    // A sharp surface (α = 1 mm) sampled finely, so the soft SDF-to-density map dilates
    // the silhouette by well under a pixel; point-sampled on both sides (one ray, one
    // raster sample per pixel centre).
    let mut config = Config::tiny();
    config.generator.samples_per_ray = 96;
    config.generator.alpha_init = 0.001;
    let s = scene(&config);
    let r = 64usize;
    let rendered = draw(&s, r as i64, true);
    let opacity = tensor_to_vec_f32(&rendered.opacity);
    let depth = tensor_to_vec_f32(&rendered.depth);
    let mesh = avatargen_geometry::TriMesh::new(
        s.bodies.vertices[0].clone(),
        s.context.model.faces.clone(),
    )
    .unwrap();
    let raster = rasterize(
        &mesh,
        &s.camera,
        r,
        r,
        &RasterOptions {
            supersampling: 1,
            ..RasterOptions::default()
        },
    )
    .unwrap();
    let (mut inter, mut union) = (0usize, 0usize);
    let mut depth_errors = Vec::new();
    for i in 0..r * r {
        let a = opacity[i] > 0.5;
        let b = raster.coverage[i] > 0.5;
        inter += (a && b) as usize;
        union += (a || b) as usize;
        if opacity[i] > 0.99 && raster.coverage[i] == 1.0 {
            depth_errors.push((depth[i] - raster.depth[i]).abs());
        }
    }
    let iou = inter as f64 / union as f64;
    depth_errors.sort_by(f32::total_cmp);
    let median = depth_errors[depth_errors.len() / 2];
    eprintln!(
        "mask IoU {iou:.4}, depth median error {median:.4} m over {} pixels",
        depth_errors.len()
    );
    assert!(
        union > 200,
        "the body should cover a good part of the image"
    );
    assert!(iou >= 0.95, "mask IoU {iou}");
    assert!(median < 0.02, "median depth error {median} m");
}

#[test]
fn culled_and_exact_renderers_agree() {
    let mut config = Config::tiny();
    config.generator.samples_per_ray = 16;
    let s = scene(&config);
    let culled = draw(&s, 24, true);
    let exact = draw(&s, 24, false);
    let diff = (&culled.features - &exact.features)
        .abs()
        .max()
        .double_value(&[]);
    let mask_diff = (&culled.opacity - &exact.opacity)
        .abs()
        .max()
        .double_value(&[]);
    eprintln!(
        "culled evaluated {} of {} samples; max feature diff {diff:.2e}, opacity diff {mask_diff:.2e}",
        culled.counts.evaluated, culled.counts.total
    );
    assert_eq!(culled.counts.total, exact.counts.total);
    assert!(culled.counts.evaluated < exact.counts.evaluated / 2);
    assert!(diff < 1e-3 && mask_diff < 1e-3, "{diff} {mask_diff}");
}
