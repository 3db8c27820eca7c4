//! Quick measures of how far a generator is along: the mask IoU between its renders and
//! the posed bodies' silhouettes (does it follow the body?) and the colour-histogram
//! distance between its images and real ones (has it learned the clothes' colours?).

use crate::data::posed::{iou, pose_labels, silhouette_mask};
use crate::data::{Dataset, Entry};
use crate::model::{BodyContext, GenerateOptions, Generator, GeneratorInput};
use anyhow::Result;
use avatargen_body::tensors::tensor_to_vec_f32;
use tch::{Device, Kind, Tensor};

/// Bins per channel of the RGB histograms (4³ = 64 bins).
const BINS: usize = 4;

#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Evaluation {
    /// Mean IoU of rendered masks (opacity > 0.5) with the labels' body silhouettes.
    pub mask_iou: f64,
    /// Total-variation distance in [0, 1] between the RGB histograms of generated and
    /// real images (0: the same colour distribution).
    pub colour_distance: f64,
}

/// Normalised 4x4x4 RGB histogram of (B, 3, H, W) images in [−1, 1].
pub fn colour_histogram(images: &Tensor) -> Vec<f64> {
    let v = tensor_to_vec_f32(&((images.to_device(Device::Cpu).permute([0, 2, 3, 1]) + 1.0) / 2.0));
    let mut h = vec![0.0; BINS * BINS * BINS];
    for p in v.chunks_exact(3) {
        let bin = |x: f32| ((x.clamp(0.0, 0.9999) * BINS as f32) as usize).min(BINS - 1);
        h[(bin(p[0]) * BINS + bin(p[1])) * BINS + bin(p[2])] += 1.0;
    }
    let total: f64 = h.iter().sum();
    h.iter().map(|x| x / total.max(1.0)).collect()
}

pub fn histogram_distance(a: &[f64], b: &[f64]) -> f64 {
    0.5 * a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>()
}

/// Renders seeds 0..n with the labels of the first n entries and compares.
pub fn evaluate(
    generator: &Generator,
    context: &BodyContext,
    dataset: &Dataset,
    n: usize,
    device: Device,
) -> Result<Evaluation> {
    let entries: Vec<&Entry> = dataset.entries().iter().take(n.max(1)).collect();
    let cameras: Vec<_> = entries.iter().map(|e| e.label.camera).collect();
    let bodies: Vec<_> = entries.iter().map(|e| e.label.body.to_vector()).collect();
    let seeds: Vec<u64> = (0..entries.len() as u64).collect();
    let input = GeneratorInput::from_seeds(
        &seeds,
        generator.config.generator.z_dim,
        &cameras,
        &cameras,
        &bodies,
        device,
    )?;
    let options = GenerateOptions::inference(&generator.config, 1.0);
    let out = tch::no_grad(|| generator.forward(context, &input, &options))?;
    let r = out.mask.size()[3] as usize;
    let masks = tensor_to_vec_f32(&out.mask);
    let labels: Vec<_> = entries.iter().map(|e| &e.label).collect();
    let posed = pose_labels(&context.model.to(Device::Cpu, Kind::Float), &labels)?;
    let mut total_iou = 0.0;
    for (i, (entry, body)) in entries.iter().zip(&posed).enumerate() {
        let reference = silhouette_mask(&body.mesh, &entry.label.camera(), r)?;
        let rendered: Vec<bool> = masks[i * r * r..(i + 1) * r * r]
            .iter()
            .map(|&m| m > 0.5)
            .collect();
        total_iou += iou(&rendered, &reference);
    }
    let mut real = Vec::new();
    for i in 0..entries.len() {
        let image = dataset.load_image(i)?;
        let t = Tensor::from_slice(&image.data)
            .view([1, image.height as i64, image.width as i64, 3])
            .permute([0, 3, 1, 2])
            .to_kind(Kind::Float)
            / 127.5
            - 1.0;
        real.push(t);
    }
    let real = Tensor::cat(&real, 0);
    Ok(Evaluation {
        mask_iou: total_iou / entries.len() as f64,
        colour_distance: histogram_distance(
            &colour_histogram(&out.image),
            &colour_histogram(&real),
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_by_hand() {
        // Two pixels: pure red and white.
        let img = Tensor::from_slice(&[1.0f32, 1.0, -1.0, 1.0, -1.0, 1.0]).view([1, 3, 1, 2]);
        let h = colour_histogram(&img);
        assert_eq!(h[(3 * BINS) * BINS], 0.5); // red: (3, 0, 0)
        assert_eq!(h[(3 * BINS + 3) * BINS + 3], 0.5); // white
        assert_eq!(histogram_distance(&h, &h), 0.0);
        let black = colour_histogram(&Tensor::full(
            [1, 3, 1, 1],
            -1.0,
            (Kind::Float, Device::Cpu),
        ));
        assert_eq!(histogram_distance(&h, &black), 1.0);
    }
}
