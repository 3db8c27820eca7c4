//! MediaPipe BlazePose's landmark network (`pose_landmark_full`, BlazePose GHUM 3D) in
//! pure Rust: the ONNX conversion in `assets/keypoints/` run by tract, with the
//! preprocessing and decoding of MediaPipe's `PoseLandmarkByRoiCpu` graph.
//!
//! The network sees one square crop of the image, 256 × 256, RGB, NHWC, values in [0, 1].
//! It returns 39 landmarks (33 body points and 6 auxiliary ones MediaPipe tracks its crop
//! with) as x, y, z, visibility and presence logits, x and y in input pixels; a pose flag;
//! a 64 × 64 heatmap per landmark; a person mask; metric "world" landmarks. MediaPipe
//! decodes them as follows (options read from MediaPipe 0.10.21's own graph configs by
//! `tools/convert_blazepose.py`, which fails if they change):
//!
//! - `TensorsToLandmarksCalculator`: x / 256, y / 256, sigmoid of visibility and presence;
//! - `RefineLandmarksFromHeatmapCalculator` (kernel 7, minimum confidence 0.5): x and y
//!   replaced by the sigmoid-weighted mean heatmap cell around them;
//! - the pose flag is already a probability; MediaPipe drops the pose at or below 0.5;
//! - `LandmarkProjectionCalculator`: back into the image through the crop's rectangle;
//! - `TensorsToLandmarksCalculator` with no scaling for the world landmarks: metres,
//!   origin between the hips, MediaPipe's axes (x towards the image's right, y down, z away
//!   from the camera: the person's left shoulder has x > 0 when they face the camera, the
//!   nose y < 0 and, facing the camera, z < 0); `WorldLandmarkProjectionCalculator` only
//!   rotates them by the crop's rotation, which is 0 for our axis-aligned crops;
//! - `TensorsToSegmentationCalculator`: a sigmoid on the person mask logits (its projection
//!   into the image is [`super::person::Mask`]).
//!
//! What differs from MediaPipe, on purpose: the crop is an axis-aligned square the caller
//! gives (MediaPipe's is rotated upright from a detector or the previous frame's
//! auxiliary landmarks; our people are upright and we know where they are), and it is
//! sampled at pixel centres (pixel i spans [i, i + 1)). MediaPipe's CPU path
//! (`warpPerspective` from the crop's corners to the tensor's corners, on 8-bit pixels)
//! maps corners onto pixel centres, a shift of ½ · |1 − side / 256| px, and rounds the
//! crop to 8 bits before dividing by 255: a sub-pixel shift and sub-level rounding, not
//! measured against MediaPipe's own binary (the tests compare with the same network fed
//! this crop). Outside the image the crop repeats the edge pixels, as MediaPipe's default
//! `BORDER_REPLICATE` does.

use crate::io::images::RgbImage;
use anyhow::{bail, ensure, Context, Result};
use std::path::{Path, PathBuf};
use tract_onnx::prelude::*;

/// Side of the network's square input, pixels.
pub const INPUT_SIZE: usize = 256;
/// Landmarks the network outputs: the body's 33 and 6 auxiliary ones.
pub const NETWORK_LANDMARKS: usize = 39;
/// Body landmarks, the ones [`Landmarks`] holds.
pub const BODY_LANDMARKS: usize = 33;
/// Values per landmark in `ld_3d`: x, y, z, visibility logit, presence logit.
const VALUES_PER_LANDMARK: usize = 5;
/// Side of the per-landmark heatmap.
const HEATMAP_SIZE: usize = 64;
/// MediaPipe's `RefineLandmarksFromHeatmapCalculator` options in this graph.
const REFINE_KERNEL: usize = 7;
const REFINE_MIN_CONFIDENCE: f32 = 0.5;
/// MediaPipe's `ThresholdingCalculator` on the pose flag.
pub const POSE_PRESENCE_THRESHOLD: f32 = 0.5;

/// The outputs this module reads, by the names the converter gave them (the model card's).
const LANDMARKS_OUTPUT: &str = "ld_3d";
const POSE_FLAG_OUTPUT: &str = "output_poseflag";
const HEATMAP_OUTPUT: &str = "output_heatmap";
const WORLD_OUTPUT: &str = "world_3d";
const SEGMENTATION_OUTPUT: &str = "output_segmentation";
/// Every output this module reads, in the order `run` returns them.
const OUTPUTS: [&str; 5] = [
    LANDMARKS_OUTPUT,
    POSE_FLAG_OUTPUT,
    HEATMAP_OUTPUT,
    WORLD_OUTPUT,
    SEGMENTATION_OUTPUT,
];
/// The auxiliary landmarks MediaPipe tracks its crop with: the crop's centre and a point
/// on its circle (`PoseLandmarksToRoi`).
pub const AUXILIARY_CENTRE: usize = 33;
pub const AUXILIARY_SCALE_POINT: usize = 34;

/// The bundled model, relative to `assets/`.
pub const MODEL_ASSET: &str = "keypoints/pose_landmark_full.onnx";

/// BlazePose's body landmarks, in its order ("left" is the person's left).
pub const LANDMARK_NAMES: [&str; BODY_LANDMARKS] = [
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
];

/// A square box in image pixels, the crop the network sees. Pixel i spans [i, i + 1), so
/// the whole of a W × H image is centred on (W / 2, H / 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SquareRegion {
    pub cx: f32,
    pub cy: f32,
    pub side: f32,
}

impl SquareRegion {
    /// The square around a whole image: its longer side, the shorter one padded equally on
    /// both sides (MediaPipe's letterbox for a full-frame ROI).
    pub fn around_image(width: usize, height: usize) -> Self {
        SquareRegion {
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            side: width.max(height) as f32,
        }
    }

    /// Image position of a point of the network input, `u`, `v` in [0, 256].
    pub fn to_image(&self, u: f32, v: f32) -> (f32, f32) {
        self.normalised_to_image(u / INPUT_SIZE as f32, v / INPUT_SIZE as f32)
    }

    /// Image position of a point given as a fraction of the square, `u`, `v` in [0, 1].
    pub fn normalised_to_image(&self, u: f32, v: f32) -> (f32, f32) {
        (
            self.cx + (u - 0.5) * self.side,
            self.cy + (v - 0.5) * self.side,
        )
    }

    /// Whether the square is usable as a crop: finite centre, positive finite side.
    pub fn is_valid(&self) -> bool {
        self.side.is_finite() && self.side > 0.0 && self.cx.is_finite() && self.cy.is_finite()
    }
}

/// One body landmark in image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Landmark {
    pub x: f32,
    pub y: f32,
    /// Probability that the point is visible (not occluded), in [0, 1].
    pub visibility: f32,
    /// Probability that the point is inside the crop, in [0, 1].
    pub presence: f32,
}

/// The 33 body landmarks of one person and the network's confidence that there is one.
#[derive(Debug, Clone, PartialEq)]
pub struct Landmarks {
    pub points: [Landmark; BODY_LANDMARKS],
    /// Probability that the crop holds a person, in [0, 1].
    pub pose_score: f32,
}

impl Landmarks {
    /// Whether MediaPipe would keep this pose (it drops it at or below 0.5).
    pub fn pose_present(&self) -> bool {
        self.pose_score > POSE_PRESENCE_THRESHOLD
    }
}

/// The network outputs the landmarks are decoded from.
#[derive(Debug, Clone)]
pub struct RawOutput {
    /// `ld_3d`: 39 × (x, y, z, visibility logit, presence logit), x and y in input pixels.
    pub landmarks: Vec<f32>,
    /// `output_poseflag`: probability of a person, in [0, 1].
    pub pose_flag: f32,
    /// `output_heatmap`: 64 × 64 × 39 logits, row-major, landmark last.
    pub heatmap: Vec<f32>,
    /// `world_3d`: 39 × (x, y, z) in metres, origin between the hips.
    pub world: Vec<f32>,
    /// `output_segmentation`: 256 × 256 person mask logits, row-major; empty from a model
    /// loaded without the mask ([`PoseLandmarker::load_without_mask`]).
    pub segmentation: Vec<f32>,
}

/// The landmark network, loaded once and run per crop. Single-threaded: run one per
/// thread for throughput.
pub struct PoseLandmarker {
    model: Arc<TypedRunnableModel>,
    path: PathBuf,
}

impl std::fmt::Debug for PoseLandmarker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseLandmarker")
            .field("path", &self.path)
            .finish()
    }
}

impl PoseLandmarker {
    /// The bundled model, `assets/keypoints/pose_landmark_full.onnx`.
    pub fn default_path() -> Result<PathBuf> {
        super::network::bundled_path(MODEL_ASSET)
    }

    /// Loads the bundled model.
    pub fn load_default() -> Result<Self> {
        Self::load(&Self::default_path()?)
    }

    /// Loads the bundled model without its person mask (for landmarks alone, as PCK).
    pub fn load_default_without_mask() -> Result<Self> {
        Self::load_without_mask(&Self::default_path()?)
    }

    /// Loads and optimises a landmark model written by `tools/convert_blazepose.py`, with
    /// every output this module reads.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_outputs(path, &OUTPUTS)
    }

    /// As [`Self::load`] but without the person mask: tract then prunes the mask's decoder,
    /// about a third of the network's time; [`RawOutput::segmentation`] is empty.
    pub fn load_without_mask(path: &Path) -> Result<Self> {
        Self::load_outputs(path, &OUTPUTS[..OUTPUTS.len() - 1])
    }

    fn load_outputs(path: &Path, outputs: &[&str]) -> Result<Self> {
        Self::build(path, outputs).with_context(|| {
            format!(
                "cannot load the BlazePose landmark model {} (expected the ONNX file that \
                 tools/convert_blazepose.py writes)",
                path.display()
            )
        })
    }

    fn build(path: &Path, outputs: &[&str]) -> Result<Self> {
        let expected = [
            vec![1, NETWORK_LANDMARKS * VALUES_PER_LANDMARK],
            vec![1, 1],
            vec![1, HEATMAP_SIZE, HEATMAP_SIZE, NETWORK_LANDMARKS],
            vec![1, NETWORK_LANDMARKS * 3],
            vec![1, INPUT_SIZE, INPUT_SIZE, 1],
        ];
        let named: Vec<(&str, Vec<usize>)> = outputs.iter().copied().zip(expected).collect();
        let model = super::network::load(path, INPUT_SIZE, &named)?;
        Ok(PoseLandmarker {
            model,
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The network on one input: 256 × 256 × 3 RGB values in [0, 1], row-major (NHWC).
    pub fn run(&self, input: &[f32]) -> Result<RawOutput> {
        ensure!(
            input.len() == INPUT_SIZE * INPUT_SIZE * 3,
            "the landmark network takes {} values (256 × 256 × 3), got {}",
            INPUT_SIZE * INPUT_SIZE * 3,
            input.len()
        );
        let tensor = Tensor::from_shape(&[1, INPUT_SIZE, INPUT_SIZE, 3], input)
            .map_err(|e| anyhow::anyhow!("input tensor: {e}"))?;
        let outputs = self
            .model
            .run(tvec!(tensor.into_tvalue()))
            .map_err(|e| anyhow::anyhow!("{}: inference failed: {e}", self.path.display()))?;
        let values = |ix: usize| -> Result<Vec<f32>> {
            let view = outputs[ix]
                .to_plain_array_view::<f32>()
                .map_err(|e| anyhow::anyhow!("output {ix}: {e}"))?;
            Ok(view.iter().copied().collect())
        };
        let pose_flag = values(1)?;
        Ok(RawOutput {
            landmarks: values(0)?,
            pose_flag: pose_flag[0],
            heatmap: values(2)?,
            world: values(3)?,
            segmentation: if outputs.len() > 4 {
                values(4)?
            } else {
                Vec::new()
            },
        })
    }

    /// The body landmarks of the person in `region`, in `image`'s pixels.
    pub fn landmarks(&self, image: &RgbImage, region: SquareRegion) -> Result<Landmarks> {
        let raw = self.run_on(image, region)?;
        decode(&raw, region)
    }

    /// The network's raw outputs for the crop `region` of `image`.
    pub fn run_on(&self, image: &RgbImage, region: SquareRegion) -> Result<RawOutput> {
        self.run(&network_input(image, region)?)
    }
}

/// What a crop holds where it reaches outside the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Border {
    /// The edge pixels repeated (OpenCV's `BORDER_REPLICATE`, the landmark crop's).
    Replicate,
    /// Black (`BORDER_ZERO`, the detector's letterbox).
    Zero,
}

/// The network input for a region: each input pixel samples the region at its centre,
/// bilinearly, with the image's edge pixels repeated outside it; values / 255.
pub fn network_input(image: &RgbImage, region: SquareRegion) -> Result<Vec<f32>> {
    resample_square(image, region, INPUT_SIZE, Border::Replicate)
}

/// `region` of `image` resampled to `size` × `size` RGB values in [0, 1], row-major: output
/// pixel j samples the region at its centre (image pixel i spans [i, i + 1)), bilinearly,
/// with `border` where a neighbour lies outside the image.
pub fn resample_square(
    image: &RgbImage,
    region: SquareRegion,
    size: usize,
    border: Border,
) -> Result<Vec<f32>> {
    ensure!(
        image.width > 0 && image.height > 0,
        "cannot crop an empty image"
    );
    ensure!(
        region.is_valid(),
        "the crop region needs a finite centre and a positive side, got {region:?}"
    );
    let step = region.side as f64 / size as f64;
    let origin_x = region.cx as f64 - region.side as f64 / 2.0;
    let origin_y = region.cy as f64 - region.side as f64 / 2.0;
    // Per output column (row): the two neighbouring image columns (rows) in index space,
    // where pixel i's centre is at i, and the weight of the second; `None` is black.
    let positions = |origin: f64, extent: usize| -> Vec<(Option<usize>, Option<usize>, f64)> {
        let last = (extent - 1) as f64;
        let index = |i: f64| match border {
            Border::Replicate => Some(i.clamp(0.0, last) as usize),
            Border::Zero => (0.0..=last).contains(&i).then_some(i as usize),
        };
        (0..size)
            .map(|j| {
                let x = origin + (j as f64 + 0.5) * step - 0.5;
                let x0 = x.floor();
                (index(x0), index(x0 + 1.0), x - x0)
            })
            .collect()
    };
    let columns = positions(origin_x, image.width);
    let rows = positions(origin_y, image.height);
    let pixel = |x: Option<usize>, y: Option<usize>, c: usize| match (x, y) {
        (Some(x), Some(y)) => image.data[3 * (y * image.width + x) + c] as f64,
        _ => 0.0,
    };
    let mut input = Vec::with_capacity(size * size * 3);
    for &(ya, yb, fy) in &rows {
        for &(xa, xb, fx) in &columns {
            for c in 0..3 {
                let top = pixel(xa, ya, c) * (1.0 - fx) + pixel(xb, ya, c) * fx;
                let bottom = pixel(xa, yb, c) * (1.0 - fx) + pixel(xb, yb, c) * fx;
                input.push(((top * (1.0 - fy) + bottom * fy) / 255.0) as f32);
            }
        }
    }
    Ok(input)
}

pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// MediaPipe's `RefineLandmarksFromHeatmap`: the normalised position (x, y in [0, 1] of
/// the crop) moved to the sigmoid-weighted mean cell of the kernel around the heatmap cell
/// it falls in, if that kernel's largest confidence reaches the minimum. Cells are
/// weighted by their index, not their centre, exactly as MediaPipe does (its landmarks
/// are what the model was tuned to give), so this keeps MediaPipe's output.
fn refine_from_heatmap(position: [f32; 2], heatmap: &[f32], landmark: usize) -> [f32; 2] {
    let size = HEATMAP_SIZE as i64;
    // Truncation towards zero, as C++'s float-to-int conversion.
    let col = (position[0] * HEATMAP_SIZE as f32) as i64;
    let row = (position[1] * HEATMAP_SIZE as f32) as i64;
    if col < 0 || col >= size || row < 0 || row >= size {
        return position;
    }
    let offset = (REFINE_KERNEL as i64 - 1) / 2;
    let (mut sum, mut weighted_col, mut weighted_row, mut max_confidence) =
        (0f32, 0f32, 0f32, 0f32);
    for r in (row - offset).max(0)..(row + offset + 1).min(size) {
        for c in (col - offset).max(0)..(col + offset + 1).min(size) {
            let index = ((r * size + c) as usize) * NETWORK_LANDMARKS + landmark;
            let confidence = sigmoid(heatmap[index]);
            sum += confidence;
            max_confidence = max_confidence.max(confidence);
            weighted_col += c as f32 * confidence;
            weighted_row += r as f32 * confidence;
        }
    }
    if max_confidence >= REFINE_MIN_CONFIDENCE && sum > 0.0 {
        [
            weighted_col / HEATMAP_SIZE as f32 / sum,
            weighted_row / HEATMAP_SIZE as f32 / sum,
        ]
    } else {
        position
    }
}

fn check_sizes(raw: &RawOutput) -> Result<()> {
    let values = NETWORK_LANDMARKS * VALUES_PER_LANDMARK;
    let cells = HEATMAP_SIZE * HEATMAP_SIZE * NETWORK_LANDMARKS;
    if raw.landmarks.len() != values || raw.heatmap.len() != cells {
        bail!(
            "network outputs of {} landmark values and {} heatmap values, expected {values} and {cells}",
            raw.landmarks.len(),
            raw.heatmap.len()
        );
    }
    Ok(())
}

/// Landmark `k` (of all 39) in image pixels: x / 256, y / 256, heatmap refinement, then
/// through the crop. The caller has checked the sizes.
fn image_point(raw: &RawOutput, k: usize, region: SquareRegion) -> [f32; 2] {
    let v = &raw.landmarks[k * VALUES_PER_LANDMARK..(k + 1) * VALUES_PER_LANDMARK];
    let normalised = [v[0] / INPUT_SIZE as f32, v[1] / INPUT_SIZE as f32];
    let [u, w] = refine_from_heatmap(normalised, &raw.heatmap, k);
    let (x, y) = region.normalised_to_image(u, w);
    [x, y]
}

/// The body landmarks in image pixels from the network's outputs for `region`.
pub fn decode(raw: &RawOutput, region: SquareRegion) -> Result<Landmarks> {
    check_sizes(raw)?;
    let mut points = [Landmark::default(); BODY_LANDMARKS];
    for (k, point) in points.iter_mut().enumerate() {
        let v = &raw.landmarks[k * VALUES_PER_LANDMARK..(k + 1) * VALUES_PER_LANDMARK];
        let [x, y] = image_point(raw, k, region);
        *point = Landmark {
            x,
            y,
            visibility: sigmoid(v[3]),
            presence: sigmoid(v[4]),
        };
    }
    Ok(Landmarks {
        points,
        pose_score: raw.pose_flag,
    })
}

/// The auxiliary landmarks 33 (centre) and 34 (scale point) in image pixels, decoded as the
/// body's (MediaPipe refines all 39 from the heatmap before splitting them off).
pub fn auxiliary_points(raw: &RawOutput, region: SquareRegion) -> Result<[[f32; 2]; 2]> {
    check_sizes(raw)?;
    Ok([
        image_point(raw, AUXILIARY_CENTRE, region),
        image_point(raw, AUXILIARY_SCALE_POINT, region),
    ])
}

/// The 33 body landmarks in metres, as the network gives them (x right, y down, z away from
/// the camera, origin between the hips; see the module docs). The crop is axis-aligned, so
/// MediaPipe's rotation back by the crop's angle is the identity.
pub fn world_landmarks(raw: &RawOutput) -> Result<[[f32; 3]; BODY_LANDMARKS]> {
    ensure!(
        raw.world.len() == NETWORK_LANDMARKS * 3,
        "network output of {} world landmark values, expected {}",
        raw.world.len(),
        NETWORK_LANDMARKS * 3
    );
    let mut world = [[0f32; 3]; BODY_LANDMARKS];
    for (k, point) in world.iter_mut().enumerate() {
        point.copy_from_slice(&raw.world[3 * k..3 * k + 3]);
    }
    Ok(world)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_region_of_a_network_sized_image_is_the_image_itself() {
        let data: Vec<u8> = (0..INPUT_SIZE * INPUT_SIZE * 3)
            .map(|i| (i * 7 % 251) as u8)
            .collect();
        let image = RgbImage::new(INPUT_SIZE, INPUT_SIZE, data.clone()).unwrap();
        let input =
            network_input(&image, SquareRegion::around_image(INPUT_SIZE, INPUT_SIZE)).unwrap();
        for (got, byte) in input.iter().zip(&data) {
            assert!((got - *byte as f32 / 255.0).abs() < 1e-6);
        }
    }

    #[test]
    fn outside_the_image_the_edge_pixels_repeat() {
        // A 2 × 1 image, black then white, seen through a region far wider than it.
        let image = RgbImage::new(2, 1, vec![0, 0, 0, 255, 255, 255]).unwrap();
        let input = network_input(
            &image,
            SquareRegion {
                cx: 1.0,
                cy: 0.5,
                side: 64.0,
            },
        )
        .unwrap();
        let at = |row: usize, col: usize| input[3 * (row * INPUT_SIZE + col)];
        for row in [0, 100, 255] {
            assert_eq!(at(row, 0), 0.0);
            assert_eq!(at(row, 255), 1.0);
        }
        // Halfway between the two pixel centres (x = 1) it is grey.
        let middle = (at(0, 127) + at(0, 128)) / 2.0;
        assert!((middle - 0.5).abs() < 1e-3, "{middle}");
    }

    #[test]
    fn a_region_maps_its_corners_and_centre_back_to_the_image() {
        let region = SquareRegion {
            cx: 40.0,
            cy: 70.0,
            side: 128.0,
        };
        assert_eq!(region.to_image(0.0, 0.0), (-24.0, 6.0));
        assert_eq!(region.to_image(128.0, 128.0), (40.0, 70.0));
        assert_eq!(region.to_image(256.0, 256.0), (104.0, 134.0));
    }

    #[test]
    fn heatmap_refinement_moves_to_the_weighted_mean_cell_only_when_confident() {
        let mut heatmap = vec![-20.0; HEATMAP_SIZE * HEATMAP_SIZE * NETWORK_LANDMARKS];
        let landmark = 3;
        let cell = |r: usize, c: usize| (r * HEATMAP_SIZE + c) * NETWORK_LANDMARKS + landmark;
        // Two equally confident cells, (row 10, col 20) and (10, 22): the mean is col 21.
        heatmap[cell(10, 20)] = 5.0;
        heatmap[cell(10, 22)] = 5.0;
        let refined = refine_from_heatmap([20.5 / 64.0, 10.5 / 64.0], &heatmap, landmark);
        assert!((refined[0] * 64.0 - 21.0).abs() < 1e-3, "{refined:?}");
        assert!((refined[1] * 64.0 - 10.0).abs() < 1e-3, "{refined:?}");
        // Another landmark's channel is untouched: not confident, position kept.
        let kept = refine_from_heatmap([0.3, 0.4], &heatmap, landmark + 1);
        assert_eq!(kept, [0.3, 0.4]);
        // Outside the crop: kept.
        assert_eq!(
            refine_from_heatmap([1.2, 0.5], &heatmap, landmark),
            [1.2, 0.5]
        );
    }
}
