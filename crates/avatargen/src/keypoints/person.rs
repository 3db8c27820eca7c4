//! Finding the person in a photo: MediaPipe's `PoseLandmarkCpu` graph for one image.
//!
//! The detector finds the most prominent person and the crop around them
//! ([`PersonDetection::region`]); the landmark network runs on that crop; its auxiliary
//! landmarks 33 (centre) and 34 (scale point) give the crop MediaPipe would track the
//! person with in the next frame (`PoseLandmarksToRoi`: the same alignment and margin as
//! the detector's); the landmark network runs again on that crop, and its outputs are the
//! result. The second crop is tighter around the body than the detector's guess, so the
//! landmarks of the second run are what MediaPipe reports on a video's second frame.
//!
//! Crops are axis-aligned squares containing MediaPipe's rotated ones (see
//! [`super::detector`]), so the world landmarks need no rotation back. The person mask is
//! `TensorsToSegmentationCalculator`'s sigmoid projected into the image as MediaPipe's
//! `WarpAffineCalculator` does (bilinear, 0 outside the crop); MediaPipe's smoothing of the
//! mask across video frames has no place for a photo.

use super::blazepose::{
    auxiliary_points, decode, sigmoid, world_landmarks, Landmarks, PoseLandmarker, RawOutput,
    SquareRegion, BODY_LANDMARKS, INPUT_SIZE,
};
use super::detector::{PersonDetection, PoseDetector, RotatedSquare};
use crate::io::images::RgbImage;
use anyhow::{ensure, Result};

/// A probability per image pixel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    /// `width * height` values in [0, 1].
    pub data: Vec<f32>,
}

impl Mask {
    /// The network's 256 × 256 mask logits for the crop `region`, as probabilities in a
    /// `width` × `height` image: each pixel whose centre lies in the crop samples the mask
    /// bilinearly at that centre (edge cells repeated), every other pixel is 0.
    pub fn from_logits(
        logits: &[f32],
        region: SquareRegion,
        width: usize,
        height: usize,
    ) -> Result<Mask> {
        ensure!(
            logits.len() == INPUT_SIZE * INPUT_SIZE,
            "a person mask of {} values, expected {} (256 × 256)",
            logits.len(),
            INPUT_SIZE * INPUT_SIZE
        );
        ensure!(
            region.is_valid(),
            "the crop region needs a finite centre and a positive side, got {region:?}"
        );
        let probability: Vec<f32> = logits.iter().map(|&v| sigmoid(v)).collect();
        let columns = mask_positions(region.cx, region.side, width);
        let rows = mask_positions(region.cy, region.side, height);
        let cell = |x: usize, y: usize| probability[y * INPUT_SIZE + x] as f64;
        let mut data = Vec::with_capacity(width * height);
        for row in &rows {
            for column in &columns {
                let value = match (row, column) {
                    (Some((ya, yb, fy)), Some((xa, xb, fx))) => {
                        let top = cell(*xa, *ya) * (1.0 - fx) + cell(*xb, *ya) * fx;
                        let bottom = cell(*xa, *yb) * (1.0 - fx) + cell(*xb, *yb) * fx;
                        top * (1.0 - fy) + bottom * fy
                    }
                    _ => 0.0,
                };
                data.push(value as f32);
            }
        }
        Ok(Mask {
            width,
            height,
            data,
        })
    }

    /// The value at pixel (x, y); 0 outside the image.
    pub fn at(&self, x: usize, y: usize) -> f32 {
        if x < self.width && y < self.height {
            self.data[y * self.width + x]
        } else {
            0.0
        }
    }
}

/// Per image column (or row) `0..extent`: where its centre falls in the mask, as the two
/// neighbouring mask cells and the weight of the second, or `None` outside the crop.
fn mask_positions(centre: f32, side: f32, extent: usize) -> Vec<Option<(usize, usize, f64)>> {
    let origin = centre as f64 - side as f64 / 2.0;
    let step = INPUT_SIZE as f64 / side as f64;
    let last = (INPUT_SIZE - 1) as f64;
    (0..extent)
        .map(|i| {
            let u = (i as f64 + 0.5 - origin) * step;
            (0.0..=INPUT_SIZE as f64).contains(&u).then(|| {
                let x = u - 0.5;
                let x0 = x.floor();
                let index = |v: f64| v.clamp(0.0, last) as usize;
                (index(x0), index(x0 + 1.0), x - x0)
            })
        })
        .collect()
}

/// The person in a photo.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// What the detector found (its first crop comes from this).
    pub detection: PersonDetection,
    /// The crop the landmarks come from (the second, tracked one).
    pub region: SquareRegion,
    /// The 33 body landmarks in image pixels.
    pub landmarks: Landmarks,
    /// The 33 body landmarks in metres, origin between the hips, MediaPipe's axes: x
    /// towards the image's right, y down, z away from the camera.
    pub world: [[f32; 3]; BODY_LANDMARKS],
    /// The probability that each image pixel shows the person.
    pub mask: Mask,
}

/// The detector and the landmark network together.
#[derive(Debug)]
pub struct PersonFinder {
    pub detector: PoseDetector,
    pub landmarker: PoseLandmarker,
}

impl PersonFinder {
    /// The bundled detector and landmark network.
    pub fn load_default() -> Result<Self> {
        Ok(PersonFinder {
            detector: PoseDetector::load_default()?,
            landmarker: PoseLandmarker::load_default()?,
        })
    }

    /// The most prominent person in `image`, or `None` when the detector finds nobody
    /// scoring 0.5 or the landmark network's pose flag is at most 0.5 on either crop.
    /// An empty image is an error.
    pub fn find(&self, image: &RgbImage) -> Result<Option<Person>> {
        let Some(detection) = self.detector.detect(image)?.into_iter().next() else {
            return Ok(None);
        };
        let Some(first) = self.landmarks_in(image, detection.region())? else {
            return Ok(None);
        };
        let [centre, scale_point] = auxiliary_points(&first.raw, first.region)?;
        let tracked = RotatedSquare::from_alignment_points(centre, scale_point).bounding_square();
        let Some(second) = self.landmarks_in(image, tracked)? else {
            return Ok(None);
        };
        Ok(Some(Person {
            detection,
            region: second.region,
            world: world_landmarks(&second.raw)?,
            mask: Mask::from_logits(
                &second.raw.segmentation,
                second.region,
                image.width,
                image.height,
            )?,
            landmarks: second.landmarks,
        }))
    }

    /// The landmark network on `region`; `None` for a degenerate region (a detection whose
    /// two alignment points coincide) or when it sees no person.
    fn landmarks_in(&self, image: &RgbImage, region: SquareRegion) -> Result<Option<CropRun>> {
        if !region.is_valid() {
            return Ok(None);
        }
        let raw = self.landmarker.run_on(image, region)?;
        let landmarks = decode(&raw, region)?;
        Ok(landmarks.pose_present().then_some(CropRun {
            region,
            raw,
            landmarks,
        }))
    }
}

/// One landmark run: its crop, outputs and decoded landmarks.
struct CropRun {
    region: SquareRegion,
    raw: RawOutput,
    landmarks: Landmarks,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mask_is_the_crops_mask_inside_it_and_zero_outside() {
        // A mask that is certain on its left half and certainly not on its right half,
        // for a crop covering x in [2, 6) and y in [0, 4) of an 8 × 4 image.
        let logits: Vec<f32> = (0..INPUT_SIZE * INPUT_SIZE)
            .map(|i| {
                if i % INPUT_SIZE < INPUT_SIZE / 2 {
                    50.0
                } else {
                    -50.0
                }
            })
            .collect();
        let region = SquareRegion {
            cx: 4.0,
            cy: 2.0,
            side: 4.0,
        };
        let mask = Mask::from_logits(&logits, region, 8, 4).unwrap();
        for y in 0..4 {
            // Outside the crop exactly 0; inside, the mask's sigmoid (1 − 2e-22 or 2e-22).
            assert_eq!(mask.at(0, y), 0.0);
            assert_eq!(mask.at(1, y), 0.0);
            assert!(mask.at(2, y) > 1.0 - 1e-6);
            assert!(mask.at(3, y) > 1.0 - 1e-6);
            assert!(mask.at(4, y) < 1e-6);
            assert_eq!(mask.at(6, y), 0.0);
            assert_eq!(mask.at(7, y), 0.0);
        }
        assert_eq!(mask.at(8, 0), 0.0);
        assert!(Mask::from_logits(&logits[1..], region, 8, 4).is_err());
        let empty = Mask::from_logits(&logits, region, 0, 0).unwrap();
        assert!(empty.data.is_empty());
    }
}
