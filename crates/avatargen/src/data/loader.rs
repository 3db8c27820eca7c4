//! Batches for training, decoded ahead of time by background threads.
//!
//! Batch `k` is item positions `[kB, (k+1)B)` of the [`Schedule`] stream (epochs run into
//! each other, as GAN training counts images, not epochs). Worker `w` of `W` builds batches
//! `w, w + W, w + 2W, …` and hands each over a bounded channel of `prefetch` slots; the
//! consumer takes batch `k` from worker `k mod W`. The order is therefore fixed by the
//! seed alone (not by the number of workers or thread timing), at most
//! `W · (prefetch + 1)` batches are held in memory, and a training step finds its batch
//! ready whenever the workers together decode faster than it consumes.
//!
//! In data-parallel training the stream's batches are global: with `world_size` W and
//! `batch_size` B (per rank), batch `k` is positions `[kWB, (k+1)WB)` and rank r builds
//! only its shard `[kWB + rB, kWB + (r+1)B)`, so the ranks together see exactly the
//! batches one process of batch WB would, and a resume at step k on any W finds them.

use super::dataset::Dataset;
use super::error::DataError;
use super::flip::mirror_camera;
use super::sampler::{rebalance_weights, view_yaw, Schedule, ScheduleCursor, YawRebalance};
use crate::io::images::RgbImage;
use avatargen_body::pose::BODY_VECTOR_LEN;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;
use tch::{Device, Kind, Tensor};

/// Settings of a [`BatchLoader`].
#[derive(Debug, Clone)]
pub struct LoaderOptions {
    pub batch_size: usize,
    pub seed: u64,
    /// Flip each image (and mirror its label) with probability 0.5.
    pub flip: bool,
    /// Draw images by inverse yaw-sector frequency instead of plain permutations.
    pub rebalance: Option<YawRebalance>,
    /// Decoding threads (at least 1).
    pub workers: usize,
    /// Finished batches each worker may hold ahead of the consumer.
    pub prefetch: usize,
    /// The stream's batch to start at: a resumed run starts at its step and gets the
    /// very batches the uninterrupted run would have (the schedule is a function of the
    /// seed and the position, so nothing before it is read).
    pub start_batch: u64,
    /// This process's rank among `world_size` data-parallel ranks (0 of 1 alone).
    pub rank: usize,
    pub world_size: usize,
}

impl Default for LoaderOptions {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        LoaderOptions {
            batch_size: 16,
            seed: 0,
            flip: true,
            rebalance: None,
            // Leave a core for the training loop itself.
            workers: cores.saturating_sub(1).clamp(1, 8),
            prefetch: 2,
            start_batch: 0,
            rank: 0,
            world_size: 1,
        }
    }
}

/// One training batch (CPU tensors; move them to the training device).
#[derive(Debug)]
pub struct Batch {
    /// (B, 3, R, R) float in [−1, 1], RGB.
    pub images: Tensor,
    /// (B, 25) camera labels (mirrored where flipped).
    pub cameras: Tensor,
    /// (B, 86) body vectors p (mirrored where flipped).
    pub bodies: Tensor,
    /// Dataset entry of each image.
    pub indices: Vec<usize>,
    /// Whether each image was flipped.
    pub flipped: Vec<bool>,
}

/// Background-decoding batch iterator over a validated [`Dataset`].
pub struct BatchLoader {
    receivers: Vec<Receiver<Result<Batch, DataError>>>,
    handles: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    next: u64,
    batches_per_epoch: usize,
}

impl BatchLoader {
    pub fn new(dataset: Arc<Dataset>, options: &LoaderOptions) -> Result<Self, DataError> {
        if options.batch_size == 0 {
            return Err(DataError::file(
                dataset.path(),
                "batch size must be at least 1",
            ));
        }
        if options.world_size == 0 || options.rank >= options.world_size {
            return Err(DataError::file(
                dataset.path(),
                format!(
                    "rank {} is not one of {} ranks",
                    options.rank, options.world_size
                ),
            ));
        }
        let weights = options.rebalance.map(|r| {
            let yaws: Vec<f32> = dataset
                .entries()
                .iter()
                .map(|e| view_yaw(&e.label))
                .collect();
            rebalance_weights(&yaws, &r)
        });
        let schedule = Schedule::new(dataset.len(), options.seed, options.flip, weights);
        let workers = options.workers.max(1);
        let stop = Arc::new(AtomicBool::new(false));
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        let start = options.start_batch;
        for worker in 0..workers {
            // Open the reader here so that a broken zip fails `new`, not the first batch.
            let reader = dataset.reader()?;
            let (sender, receiver) = sync_channel(options.prefetch);
            let job = Worker {
                dataset: Arc::clone(&dataset),
                cursor: ScheduleCursor::new(schedule.clone()),
                batch_size: options.batch_size,
                shard_start: options.rank * options.batch_size,
                global_batch: options.world_size * options.batch_size,
                stop: Arc::clone(&stop),
            };
            let handle = std::thread::Builder::new()
                .name(format!("avatargen-data-{worker}"))
                .spawn(move || {
                    let mut job = job;
                    let mut reader = reader;
                    let mut k = start + worker as u64;
                    while !job.stop.load(Ordering::Relaxed) {
                        let batch = job.build(&mut reader, k);
                        if sender.send(batch).is_err() {
                            break;
                        }
                        k += workers as u64;
                    }
                })
                .map_err(|e| {
                    DataError::file(dataset.path(), format!("cannot start a thread: {e}"))
                })?;
            receivers.push(receiver);
            handles.push(handle);
        }
        Ok(BatchLoader {
            receivers,
            handles,
            stop,
            next: 0,
            batches_per_epoch: dataset
                .len()
                .div_ceil(options.batch_size * options.world_size),
        })
    }

    /// The next batch (blocks only when the workers are behind).
    pub fn next_batch(&mut self) -> Result<Batch, DataError> {
        let worker = (self.next % self.receivers.len() as u64) as usize;
        self.next += 1;
        self.receivers[worker]
            .recv()
            .unwrap_or_else(|_| Err(DataError::file("data loader", "a decoding thread stopped")))
    }

    /// Batches that cover about one epoch.
    pub fn batches_per_epoch(&self) -> usize {
        self.batches_per_epoch
    }
}

impl Iterator for BatchLoader {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_batch())
    }
}

impl Drop for BatchLoader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receivers wakes workers blocked on a full channel.
        self.receivers.clear();
        for handle in self.handles.drain(..) {
            let _ = handle.join();
        }
    }
}

struct Worker {
    dataset: Arc<Dataset>,
    cursor: ScheduleCursor,
    batch_size: usize,
    /// Where this rank's shard starts in a global batch, and the global batch's size.
    shard_start: usize,
    global_batch: usize,
    stop: Arc<AtomicBool>,
}

impl Worker {
    fn build(
        &mut self,
        reader: &mut super::folder::SourceReader,
        k: u64,
    ) -> Result<Batch, DataError> {
        let b = self.batch_size;
        let r = self.dataset.resolution();
        let plane = r * r;
        let (bi, ri) = (b as i64, r as i64);
        // Decode straight into the batch tensor: building a Vec and copying it in
        // (`Tensor::from_slice`) cost as much as decoding the PNGs at 512².
        let images = Tensor::empty([bi, 3, ri, ri], (Kind::Float, Device::Cpu));
        let len = b * 3 * plane;
        // SAFETY: `images` was just allocated here as a contiguous CPU f32 tensor of
        // exactly `len` elements; nothing else refers to its storage until it is
        // returned, after the last use of `pixels`.
        let pixels = unsafe { std::slice::from_raw_parts_mut(images.data_ptr() as *mut f32, len) };
        let mut cameras = Vec::with_capacity(b * CAMERA_LABEL_LEN);
        let mut bodies = Vec::with_capacity(b * BODY_VECTOR_LEN);
        let mut indices = Vec::with_capacity(b);
        let mut flipped = Vec::with_capacity(b);
        for slot in 0..b {
            let position = k * self.global_batch as u64 + (self.shard_start + slot) as u64;
            let (index, flip) = self.cursor.item(position);
            let image = self.dataset.read_image(reader, index)?;
            to_chw(
                &image,
                flip,
                &mut pixels[slot * 3 * plane..(slot + 1) * 3 * plane],
            );
            let label = &self.dataset.entry(index).label;
            if flip {
                cameras.extend_from_slice(&mirror_camera(&label.camera));
                bodies.extend(label.body.mirrored().to_vector());
            } else {
                cameras.extend_from_slice(&label.camera);
                bodies.extend(label.body.to_vector());
            }
            indices.push(index);
            flipped.push(flip);
        }
        Ok(Batch {
            images,
            cameras: Tensor::from_slice(&cameras).view([bi, CAMERA_LABEL_LEN as i64]),
            bodies: Tensor::from_slice(&bodies).view([bi, BODY_VECTOR_LEN as i64]),
            indices,
            flipped,
        })
    }
}

/// Interleaved 8-bit RGB to planar floats in [−1, 1], mirrored left-right if `flip`.
/// Written with iterators and a lookup table so the compiler drops bounds checks: this
/// runs once per pixel of every training image.
fn to_chw(image: &RgbImage, flip: bool, out: &mut [f32]) {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    let lut = LUT.get_or_init(|| std::array::from_fn(|v| v as f32 * (2.0 / 255.0) - 1.0));
    let w = image.width;
    let plane = w * image.height;
    let (red, rest) = out.split_at_mut(plane);
    let (green, blue) = rest.split_at_mut(plane);
    let rows = image.data.chunks_exact(3 * w);
    let outs = red
        .chunks_exact_mut(w)
        .zip(green.chunks_exact_mut(w))
        .zip(blue.chunks_exact_mut(w));
    for (row, ((r, g), b)) in rows.zip(outs) {
        let pixels = row.chunks_exact(3);
        let targets = r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut());
        let put = |((r, g), b): ((&mut f32, &mut f32), &mut f32), p: &[u8]| {
            *r = lut[p[0] as usize];
            *g = lut[p[1] as usize];
            *b = lut[p[2] as usize];
        };
        if flip {
            targets.zip(pixels.rev()).for_each(|(t, p)| put(t, p));
        } else {
            targets.zip(pixels).for_each(|(t, p)| put(t, p));
        }
    }
}

/// Converts a (3, R, R) image tensor in [−1, 1] back to 8-bit RGB (previews, tests).
pub fn tensor_to_image(image: &Tensor) -> RgbImage {
    let size = image.size();
    let (h, w) = (size[1] as usize, size[2] as usize);
    let hwc = ((image.to_kind(tch::Kind::Float).clamp(-1.0, 1.0) + 1.0) * 127.5)
        .round()
        .permute([1, 2, 0])
        .contiguous()
        .to_kind(tch::Kind::Uint8)
        .view([-1]);
    let mut data = vec![0u8; w * h * 3];
    hwc.copy_data(&mut data, w * h * 3);
    RgbImage {
        width: w,
        height: h,
        data,
    }
}
