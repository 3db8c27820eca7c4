//! MediaPipe BlazePose's person detector (`pose_detection`) in pure Rust: the ONNX
//! conversion in `assets/keypoints/` run by tract, with the preprocessing and decoding of
//! MediaPipe's `PoseDetectionCpu` graph and the crop of its `PoseDetectionToRoi` graph.
//!
//! The detector sees the whole image letterboxed into 224 × 224 (the square of side
//! max(W, H) around the image, black outside it), RGB, NHWC, values in [-1, 1]. For each
//! of 2254 SSD anchors it gives 12 numbers (a box's centre offset and size, then 4
//! keypoints, x before y, in input pixels relative to the anchor) and a score logit. The
//! box frames the head; the keypoints are the hip centre, a point on the circle around the
//! whole body, the shoulder centre and a point on the upper body's circle. MediaPipe
//! decodes them as follows (options read from MediaPipe 0.10.21's own graph configs by
//! `tools/convert_blazepose.py`, which fails if they change):
//!
//! - `SsdAnchorsCalculator`: strides 8, 16, 32, 32, 32 over 224², anchor offset 0.5, one
//!   aspect ratio (1) plus the interpolated scale, layers of equal stride merged, fixed
//!   anchor size (w = h = 1): 28² · 2 + 14² · 2 + 7² · 6 = 2254 anchors;
//! - `TensorsToDetectionsCalculator`: offsets / 224 plus the anchor's centre, sizes / 224,
//!   logits clipped to ±100 and put through a sigmoid, kept at or above 0.5;
//! - `NonMaxSuppressionCalculator`, weighted: detections overlapping the best one by an IoU
//!   above 0.3 are averaged into it, weighted by score;
//! - `DetectionLetterboxRemovalCalculator`: back through the letterbox into the image;
//! - `AlignmentPointsRectsCalculator` + `RectTransformationCalculator` (the crop for the
//!   landmark network): a square around keypoint 0 of side 1.25 · 2 · |keypoint 1 −
//!   keypoint 0|, rotated so that keypoint 1 is straight above keypoint 0.
//!
//! What differs from MediaPipe, on purpose: the landmark crop is axis-aligned (our
//! [`SquareRegion`]), the smallest such square containing MediaPipe's rotated one. People in
//! photos are upright nearly always, so the rotation is small and the square barely larger
//! (about 5 % for 3°); an upright crop keeps the landmark code and PCK's crops one kind.
//! And as in [`super::blazepose`], the letterbox is sampled at pixel centres.

use super::blazepose::{resample_square, Border, SquareRegion};
use crate::io::images::RgbImage;
use anyhow::{ensure, Context, Result};
use std::f32::consts::{FRAC_PI_2, PI};
use std::path::{Path, PathBuf};
use tract_onnx::prelude::*;

/// Side of the detector's square input, pixels.
pub const DETECTOR_INPUT_SIZE: usize = 224;
/// Anchors, one prediction each.
pub const ANCHOR_COUNT: usize = 2254;
/// Numbers per anchor in `regressors`: box x, y, w, h, then 4 keypoints' x, y.
const COORDS_PER_ANCHOR: usize = 12;
/// Keypoints per detection: hip centre, full-body circle point, shoulder centre,
/// upper-body circle point.
pub const DETECTION_KEYPOINTS: usize = 4;
/// `SsdAnchorsCalculator`: the layers' strides (equal neighbours are merged), anchors per
/// cell and layer (aspect ratio 1 and the interpolated scale), the cell offset.
const ANCHOR_STRIDES: [usize; 5] = [8, 16, 32, 32, 32];
const ANCHORS_PER_CELL_AND_LAYER: usize = 2;
const ANCHOR_OFFSET: f32 = 0.5;
/// `TensorsToDetectionsCalculator`: x, y, w, h scales, score clipping, score threshold.
const COORD_SCALE: f32 = 224.0;
const SCORE_CLIPPING: f32 = 100.0;
pub const MIN_DETECTION_SCORE: f32 = 0.5;
/// `NonMaxSuppressionCalculator`: IoU above which detections are merged.
const MIN_SUPPRESSION_IOU: f32 = 0.3;
/// `PoseDetectionToRoi` and `PoseLandmarksToRoi`: the crop's margin and the direction its
/// alignment vector is turned to (straight up in the image).
pub const ROI_SCALE: f32 = 1.25;
const ROI_TARGET_ANGLE: f32 = FRAC_PI_2;

const REGRESSORS_OUTPUT: &str = "regressors";
const SCORES_OUTPUT: &str = "classificators";

/// The bundled model, relative to `assets/`.
pub const DETECTOR_ASSET: &str = "keypoints/pose_detection.onnx";

/// An anchor's centre, as a fraction of the detector input (its size is fixed at 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub x: f32,
    pub y: f32,
}

/// MediaPipe's `SsdAnchorsCalculator` for this detector: per run of layers of equal
/// stride, cells in row-major order, each with two anchors per merged layer at its centre.
pub fn ssd_anchors() -> Vec<Anchor> {
    let mut anchors = Vec::with_capacity(ANCHOR_COUNT);
    let mut layer = 0;
    while layer < ANCHOR_STRIDES.len() {
        let stride = ANCHOR_STRIDES[layer];
        let merged = ANCHOR_STRIDES[layer..]
            .iter()
            .take_while(|&&s| s == stride)
            .count();
        let cells = DETECTOR_INPUT_SIZE.div_ceil(stride);
        for y in 0..cells {
            for x in 0..cells {
                let anchor = Anchor {
                    x: (x as f32 + ANCHOR_OFFSET) / cells as f32,
                    y: (y as f32 + ANCHOR_OFFSET) / cells as f32,
                };
                anchors.extend(std::iter::repeat_n(
                    anchor,
                    merged * ANCHORS_PER_CELL_AND_LAYER,
                ));
            }
        }
        layer += merged;
    }
    anchors
}

/// An axis-aligned box in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelBox {
    pub x_min: f32,
    pub y_min: f32,
    pub x_max: f32,
    pub y_max: f32,
}

impl PixelBox {
    fn area(&self) -> f32 {
        (self.x_max - self.x_min) * (self.y_max - self.y_min)
    }

    /// Intersection over union, 0 for disjoint boxes (MediaPipe's `OverlapSimilarity`).
    pub fn iou(&self, other: &PixelBox) -> f32 {
        let width = self.x_max.min(other.x_max) - self.x_min.max(other.x_min);
        let height = self.y_max.min(other.y_max) - self.y_min.max(other.y_min);
        if width < 0.0 || height < 0.0 {
            return 0.0;
        }
        let intersection = width * height;
        let union = self.area() + other.area() - intersection;
        if union > 0.0 {
            intersection / union
        } else {
            0.0
        }
    }
}

/// One person the detector found.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonDetection {
    /// Probability that this is a person, in [0.5, 1].
    pub score: f32,
    /// The box the detector frames (the head), image pixels.
    pub face_box: PixelBox,
    /// Hip centre, full-body circle point, shoulder centre, upper-body circle point, image
    /// pixels (x, y).
    pub keypoints: [[f32; 2]; DETECTION_KEYPOINTS],
}

impl PersonDetection {
    /// MediaPipe's `PoseDetectionToRoi`: the rotated square the landmark network should see.
    pub fn rotated_region(&self) -> RotatedSquare {
        RotatedSquare::from_alignment_points(self.keypoints[0], self.keypoints[1])
    }

    /// The axis-aligned crop for the landmark network: the smallest square containing
    /// [`Self::rotated_region`].
    pub fn region(&self) -> SquareRegion {
        self.rotated_region().bounding_square()
    }
}

/// A square in image pixels turned by `rotation` radians about its centre (MediaPipe's
/// `NormalizedRect` in pixels, its `rotation` as MediaPipe computes it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotatedSquare {
    pub cx: f32,
    pub cy: f32,
    pub side: f32,
    /// In [-π, π).
    pub rotation: f32,
}

impl RotatedSquare {
    /// MediaPipe's `AlignmentPointsRectsCalculator` (target angle 90°) then
    /// `RectTransformationCalculator` (scale 1.25, square on the long side): centred on
    /// `centre`, side 1.25 · 2 · |scale_point − centre|, rotation 90° − atan2(−dy, dx).
    pub fn from_alignment_points(centre: [f32; 2], scale_point: [f32; 2]) -> Self {
        let (dx, dy) = (scale_point[0] - centre[0], scale_point[1] - centre[1]);
        RotatedSquare {
            cx: centre[0],
            cy: centre[1],
            side: ROI_SCALE * 2.0 * dx.hypot(dy),
            rotation: normalise_radians(ROI_TARGET_ANGLE - (-dy).atan2(dx)),
        }
    }

    /// The smallest axis-aligned square containing this one: side · (|cos r| + |sin r|).
    pub fn bounding_square(&self) -> SquareRegion {
        let (sin, cos) = self.rotation.sin_cos();
        SquareRegion {
            cx: self.cx,
            cy: self.cy,
            side: self.side * (cos.abs() + sin.abs()),
        }
    }
}

/// MediaPipe's `NormalizeRadians`: the angle in [-π, π).
fn normalise_radians(angle: f32) -> f32 {
    angle - 2.0 * PI * ((angle + PI) / (2.0 * PI)).floor()
}

/// The detector outputs the detections are decoded from.
#[derive(Debug, Clone)]
pub struct RawDetections {
    /// `regressors`: 2254 × 12, see [`ssd_anchors`] for the anchor order.
    pub regressors: Vec<f32>,
    /// `classificators`: 2254 score logits.
    pub logits: Vec<f32>,
}

/// The person detector, loaded once and run per image. Single-threaded: run one per thread
/// for throughput.
pub struct PoseDetector {
    model: Arc<TypedRunnableModel>,
    path: PathBuf,
    anchors: Vec<Anchor>,
}

impl std::fmt::Debug for PoseDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseDetector")
            .field("path", &self.path)
            .finish()
    }
}

impl PoseDetector {
    /// The bundled model, `assets/keypoints/pose_detection.onnx`.
    pub fn default_path() -> Result<PathBuf> {
        super::network::bundled_path(DETECTOR_ASSET)
    }

    /// Loads the bundled model.
    pub fn load_default() -> Result<Self> {
        Self::load(&Self::default_path()?)
    }

    /// Loads and optimises a detector written by `tools/convert_blazepose.py`.
    pub fn load(path: &Path) -> Result<Self> {
        Self::build(path).with_context(|| {
            format!(
                "cannot load the BlazePose person detector {} (expected the ONNX file that \
                 tools/convert_blazepose.py writes)",
                path.display()
            )
        })
    }

    fn build(path: &Path) -> Result<Self> {
        let model = super::network::load(
            path,
            DETECTOR_INPUT_SIZE,
            &[
                (REGRESSORS_OUTPUT, vec![1, ANCHOR_COUNT, COORDS_PER_ANCHOR]),
                (SCORES_OUTPUT, vec![1, ANCHOR_COUNT, 1]),
            ],
        )?;
        Ok(PoseDetector {
            model,
            path: path.to_path_buf(),
            anchors: ssd_anchors(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The network on one input: 224 × 224 × 3 RGB values in [-1, 1], row-major (NHWC).
    pub fn run(&self, input: &[f32]) -> Result<RawDetections> {
        let size = DETECTOR_INPUT_SIZE;
        ensure!(
            input.len() == size * size * 3,
            "the person detector takes {} values (224 × 224 × 3), got {}",
            size * size * 3,
            input.len()
        );
        let tensor = Tensor::from_shape(&[1, size, size, 3], input)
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
        Ok(RawDetections {
            regressors: values(0)?,
            logits: values(1)?,
        })
    }

    /// The people in `image`, best first (usually one: the detector finds the most
    /// prominent person). Empty when none scores 0.5.
    pub fn detect(&self, image: &RgbImage) -> Result<Vec<PersonDetection>> {
        let raw = self.run(&detector_input(image)?)?;
        decode_detections(&raw, &self.anchors, letterbox(image))
    }
}

/// The square the detector sees of `image`: its longer side, centred (the letterbox).
pub fn letterbox(image: &RgbImage) -> SquareRegion {
    SquareRegion::around_image(image.width, image.height)
}

/// The detector input: `image` letterboxed into 224 × 224, black outside, values in [-1, 1].
pub fn detector_input(image: &RgbImage) -> Result<Vec<f32>> {
    let mut input = resample_square(image, letterbox(image), DETECTOR_INPUT_SIZE, Border::Zero)?;
    for value in &mut input {
        *value = *value * 2.0 - 1.0;
    }
    Ok(input)
}

/// Detections in image pixels from the detector's outputs: decoded per anchor, thresholded,
/// merged by weighted non-maximum suppression and mapped out of the `letterbox` square.
pub fn decode_detections(
    raw: &RawDetections,
    anchors: &[Anchor],
    letterbox: SquareRegion,
) -> Result<Vec<PersonDetection>> {
    ensure!(
        anchors.len() == ANCHOR_COUNT
            && raw.regressors.len() == ANCHOR_COUNT * COORDS_PER_ANCHOR
            && raw.logits.len() == ANCHOR_COUNT,
        "detector outputs of {} regressor values and {} scores for {} anchors, expected {} and {ANCHOR_COUNT} for {ANCHOR_COUNT}",
        raw.regressors.len(),
        raw.logits.len(),
        anchors.len(),
        ANCHOR_COUNT * COORDS_PER_ANCHOR
    );
    let candidates: Vec<PersonDetection> = anchors
        .iter()
        .enumerate()
        .filter_map(|(i, anchor)| {
            let score =
                super::blazepose::sigmoid(raw.logits[i].clamp(-SCORE_CLIPPING, SCORE_CLIPPING));
            let values = &raw.regressors[i * COORDS_PER_ANCHOR..(i + 1) * COORDS_PER_ANCHOR];
            (score >= MIN_DETECTION_SCORE)
                .then(|| decode_anchor(values, *anchor, score))
                .flatten()
        })
        .collect();
    Ok(weighted_non_max_suppression(candidates)
        .into_iter()
        .map(|d| to_image(&d, letterbox))
        .collect())
}

/// One anchor's prediction, normalised to the detector input; `None` for a box of negative
/// (or NaN) size, which MediaPipe drops.
fn decode_anchor(values: &[f32], anchor: Anchor, score: f32) -> Option<PersonDetection> {
    let (cx, cy) = (
        values[0] / COORD_SCALE + anchor.x,
        values[1] / COORD_SCALE + anchor.y,
    );
    let (w, h) = (values[2] / COORD_SCALE, values[3] / COORD_SCALE);
    if !(w >= 0.0 && h >= 0.0) {
        return None;
    }
    let mut keypoints = [[0f32; 2]; DETECTION_KEYPOINTS];
    for (k, point) in keypoints.iter_mut().enumerate() {
        *point = [
            values[4 + 2 * k] / COORD_SCALE + anchor.x,
            values[5 + 2 * k] / COORD_SCALE + anchor.y,
        ];
    }
    Some(PersonDetection {
        score,
        face_box: PixelBox {
            x_min: cx - w / 2.0,
            y_min: cy - h / 2.0,
            x_max: cx + w / 2.0,
            y_max: cy + h / 2.0,
        },
        keypoints,
    })
}

/// MediaPipe's weighted non-maximum suppression: take the best remaining detection; every
/// remaining one overlapping it by IoU > 0.3 (itself included) is averaged, weighted by
/// score, into one detection with the best one's score; repeat with the rest.
fn weighted_non_max_suppression(mut detections: Vec<PersonDetection>) -> Vec<PersonDetection> {
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut merged = Vec::new();
    while let Some(best) = detections.first().cloned() {
        let (group, rest): (Vec<_>, Vec<_>) = detections
            .into_iter()
            .partition(|d| d.face_box.iou(&best.face_box) > MIN_SUPPRESSION_IOU);
        merged.push(weighted_mean(&group, best.score));
        detections = rest;
    }
    merged
}

/// The score-weighted mean of `group`'s boxes and keypoints, with score `score`.
fn weighted_mean(group: &[PersonDetection], score: f32) -> PersonDetection {
    let total: f32 = group.iter().map(|d| d.score).sum();
    let mean = |value: &dyn Fn(&PersonDetection) -> f32| {
        group.iter().map(|d| value(d) * d.score).sum::<f32>() / total
    };
    let mut keypoints = [[0f32; 2]; DETECTION_KEYPOINTS];
    for (k, point) in keypoints.iter_mut().enumerate() {
        *point = [mean(&|d| d.keypoints[k][0]), mean(&|d| d.keypoints[k][1])];
    }
    PersonDetection {
        score,
        face_box: PixelBox {
            x_min: mean(&|d| d.face_box.x_min),
            y_min: mean(&|d| d.face_box.y_min),
            x_max: mean(&|d| d.face_box.x_max),
            y_max: mean(&|d| d.face_box.y_max),
        },
        keypoints,
    }
}

/// A detection normalised to the letterbox square, in image pixels.
fn to_image(detection: &PersonDetection, letterbox: SquareRegion) -> PersonDetection {
    let point = |[u, v]: [f32; 2]| {
        let (x, y) = letterbox.normalised_to_image(u, v);
        [x, y]
    };
    let [x_min, y_min] = point([detection.face_box.x_min, detection.face_box.y_min]);
    let [x_max, y_max] = point([detection.face_box.x_max, detection.face_box.y_max]);
    PersonDetection {
        score: detection.score,
        face_box: PixelBox {
            x_min,
            y_min,
            x_max,
            y_max,
        },
        keypoints: detection.keypoints.map(point),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_are_mediapipes_2254_cell_centres() {
        let anchors = ssd_anchors();
        assert_eq!(anchors.len(), ANCHOR_COUNT);
        // Stride 8: 28 × 28 cells, two anchors each; the first cell's centre is 0.5 / 28.
        assert_eq!(
            anchors[0],
            Anchor {
                x: 0.5 / 28.0,
                y: 0.5 / 28.0
            }
        );
        assert_eq!(anchors[1], anchors[0]);
        assert_eq!(
            anchors[2],
            Anchor {
                x: 1.5 / 28.0,
                y: 0.5 / 28.0
            }
        );
        assert_eq!(
            anchors[2 * 28 * 28 - 1],
            Anchor {
                x: 27.5 / 28.0,
                y: 27.5 / 28.0
            }
        );
        // Stride 16: 14 × 14, two each.
        assert_eq!(
            anchors[1568],
            Anchor {
                x: 0.5 / 14.0,
                y: 0.5 / 14.0
            }
        );
        // Stride 32 three times, merged: 7 × 7 cells, six each.
        let first_32 = 1568 + 2 * 14 * 14;
        assert_eq!(
            anchors[first_32],
            Anchor {
                x: 0.5 / 7.0,
                y: 0.5 / 7.0
            }
        );
        assert_eq!(anchors[first_32 + 5], anchors[first_32]);
        assert_eq!(
            anchors[first_32 + 6],
            Anchor {
                x: 1.5 / 7.0,
                y: 0.5 / 7.0
            }
        );
    }

    #[test]
    fn an_upright_person_gets_an_unrotated_square_and_a_leaning_one_a_larger_crop() {
        // Scale point 100 px straight above the hips: no rotation, side 1.25 · 200.
        let upright = RotatedSquare::from_alignment_points([50.0, 300.0], [50.0, 200.0]);
        assert!(upright.rotation.abs() < 1e-6, "{upright:?}");
        assert!((upright.side - 250.0).abs() < 1e-4);
        assert_eq!(upright.bounding_square().side, upright.side);
        // Leaning 45° to the image's right (scale point up and right): rotation π/4, and
        // the axis-aligned square containing the crop is √2 larger.
        let leaning = RotatedSquare::from_alignment_points([0.0, 0.0], [10.0, -10.0]);
        assert!((leaning.rotation - PI / 4.0).abs() < 1e-6, "{leaning:?}");
        let square = leaning.bounding_square();
        assert!((square.side - leaning.side * 2f32.sqrt()).abs() < 1e-3);
        // Upside down: rotation −π, normalised into [−π, π).
        let flipped = RotatedSquare::from_alignment_points([0.0, 0.0], [0.0, 10.0]);
        assert!((flipped.rotation.abs() - PI).abs() < 1e-6, "{flipped:?}");
    }

    fn detection(score: f32, x_min: f32, keypoint_x: f32) -> PersonDetection {
        PersonDetection {
            score,
            face_box: PixelBox {
                x_min,
                y_min: 0.0,
                x_max: x_min + 1.0,
                y_max: 1.0,
            },
            keypoints: [[keypoint_x, 0.0]; DETECTION_KEYPOINTS],
        }
    }

    #[test]
    fn weighted_suppression_averages_overlapping_detections_by_score() {
        // Two overlapping (IoU 0.6 / 1.4 ≈ 0.43 > 0.3) and one apart.
        let merged = weighted_non_max_suppression(vec![
            detection(0.6, 0.4, 2.0),
            detection(0.9, 0.0, 1.0),
            detection(0.7, 5.0, 9.0),
        ]);
        assert_eq!(merged.len(), 2);
        assert_eq!(merged[0].score, 0.9);
        let expected_x = (0.9 * 0.0 + 0.6 * 0.4) / 1.5;
        assert!((merged[0].face_box.x_min - expected_x).abs() < 1e-6);
        let expected_keypoint = (0.9 * 1.0 + 0.6 * 2.0) / 1.5;
        assert!((merged[0].keypoints[3][0] - expected_keypoint).abs() < 1e-6);
        assert_eq!(merged[1], detection(0.7, 5.0, 9.0));
        assert!(weighted_non_max_suppression(Vec::new()).is_empty());
    }

    #[test]
    fn the_letterbox_pads_the_short_side_black() {
        // A white 8 × 2 image: the square is 8 × 8, rows 3 px above and below it black.
        let image = RgbImage::filled(8, 2, [255, 255, 255]);
        let input = detector_input(&image).unwrap();
        let at = |row: usize, col: usize| input[3 * (row * DETECTOR_INPUT_SIZE + col)];
        assert_eq!(at(0, 112), -1.0);
        assert_eq!(at(223, 112), -1.0);
        assert_eq!(at(112, 112), 1.0);
        // Half a pixel beyond the last pixel centre the black border blends in.
        assert!(at(112, 0) < 1.0 && at(112, 0) > -1.0);
        assert!(detector_input(&RgbImage::filled(0, 0, [0, 0, 0])).is_err());
    }
}
