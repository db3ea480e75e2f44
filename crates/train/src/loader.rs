//! The data loader: worker threads that decode JPEGs, resize them to the model input (the
//! intrinsics scaled alike), apply the forward-motion augmentation and build the targets,
//! while the training step runs.
//!
//! # Order
//!
//! The train split is an endless stream of epochs, each a permutation of the samples drawn
//! from the seed and the epoch number ([`epoch_order`]). Step `s` takes stream positions
//! `s · B .. (s + 1) · B`; the augmentation of position `p` draws from its own seeded
//! stream. A batch is therefore a function of `(seed, step)` alone: the thread count does
//! not change it, and a resumed run sees exactly the batches the interrupted one would
//! have seen.
//!
//! # Threads
//!
//! Worker `w` of `T` prepares steps `first + w, first + w + T, ...` and hands them over a
//! bounded channel of its own (`prefetch` batches); the consumer reads the channels in
//! turn, so the order is fixed and at most `T · prefetch` batches wait in memory. Dropping
//! the [`Loader`] stops the workers.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use burn::prelude::*;
use dataset::{Dataset, SampleRecord};
use geom::{Parametrisation, Rng, Roi};
use model::{SampleCamera, StsuInput};
use scene::{ClassList, Scene};

use crate::config::AugmentConfig;
use crate::targets::SampleTargets;

/// Why a sample cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoaderError {
    /// The image cannot be read or decoded.
    #[error("{}: cannot read the image of sample {token:?}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The sample.
        token: String,
        /// What went wrong.
        message: String,
    },
    /// The ground truth does not fit the model.
    #[error("{}: {message}", path.display())]
    Targets {
        /// The dataset's samples file.
        path: PathBuf,
        /// The target builder's message (names the sample and the field).
        message: String,
    },
    /// A worker thread stopped unexpectedly.
    #[error("a data loader worker stopped unexpectedly")]
    WorkerLost,
}

/// What the loader needs to know besides the dataset.
#[derive(Clone, Debug)]
pub struct LoaderSettings {
    /// The model input `[H, W]`.
    pub input_size: [usize; 2],
    /// Samples per batch.
    pub batch_size: usize,
    /// Seed of the order and the augmentation.
    pub seed: u64,
    /// Worker threads (at least 1).
    pub threads: usize,
    /// Batches each worker may prepare ahead.
    pub prefetch: usize,
    /// The augmentation.
    pub augment: AugmentConfig,
    /// The model's classes.
    pub classes: ClassList,
    /// The model's control points per lane.
    pub num_control: usize,
}

/// One sample, ready for the network.
#[derive(Clone, Debug)]
pub struct PreparedSample {
    /// CHW RGB in `[0, 1]` at the model input size.
    pub pixels: Vec<f32>,
    /// The camera at the model input size.
    pub camera: SampleCamera,
    /// The (possibly moved) ground truth.
    pub scene: Scene,
    /// The forward motion applied (metres; 0: none).
    pub beta: f64,
}

/// A batch on the host.
#[derive(Clone, Debug)]
pub struct HostBatch {
    /// The step this batch is for.
    pub step: u64,
    /// Indices into the dataset's samples.
    pub indices: Vec<usize>,
    /// `[B, 3, H, W]` pixels, row-major.
    pub pixels: Vec<f32>,
    /// One camera per sample.
    pub cameras: Vec<SampleCamera>,
    /// One target set per sample.
    pub targets: Vec<SampleTargets>,
    /// The model input size `[H, W]`.
    pub input_size: [usize; 2],
}

impl HostBatch {
    /// The batch as network input on `device`.
    pub fn to_input(&self, device: &Device) -> StsuInput {
        let [h, w] = self.input_size;
        let images = Tensor::<4>::from_data(
            TensorData::new(self.pixels.clone(), [self.cameras.len(), 3, h, w]),
            device,
        );
        StsuInput::new(images, &self.cameras)
    }

    /// The batch size.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    /// The batch cut into at most `n` consecutive shards whose sizes differ by at most one
    /// (fewer when the batch has fewer than `n` samples; none empty), for data-parallel
    /// workers.
    pub fn shards(&self, n: usize) -> Vec<HostBatch> {
        let len = self.len();
        let n = n.clamp(1, len.max(1));
        let per_sample = self.pixels.len() / len.max(1);
        let mut out = Vec::with_capacity(n);
        let mut start = 0;
        for k in 0..n {
            let end = start + len / n + usize::from(k < len % n);
            if end > start {
                out.push(HostBatch {
                    step: self.step,
                    indices: self.indices[start..end].to_vec(),
                    pixels: self.pixels[start * per_sample..end * per_sample].to_vec(),
                    cameras: self.cameras[start..end].to_vec(),
                    targets: self.targets[start..end].to_vec(),
                    input_size: self.input_size,
                });
            }
            start = end;
        }
        out
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }
}

/// The permutation of `0..n` for epoch `epoch` (Fisher–Yates from a seeded stream).
pub fn epoch_order(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut rng = Rng::new(mix(seed, epoch ^ 0xE90C_0000_0000_0000));
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.int(0, i);
        order.swap(i, j);
    }
    order
}

/// Positions in `0..n` (of the train list) of the samples of `step`.
pub fn step_positions(n: usize, batch_size: usize, seed: u64, step: u64) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(batch_size);
    let mut cached: Option<(u64, Vec<usize>)> = None;
    for k in 0..batch_size as u64 {
        let p = step * batch_size as u64 + k;
        let (epoch, i) = (p / n as u64, (p % n as u64) as usize);
        if cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
            cached = Some((epoch, epoch_order(n, seed, epoch)));
        }
        if let Some((_, order)) = &cached {
            out.push(order[i]);
        }
    }
    out
}

fn mix(a: u64, b: u64) -> u64 {
    let x = Rng::new(a).next_u64();
    let y = Rng::new(b.wrapping_add(0x5851_F42D_4C95_7F2D)).next_u64();
    x ^ y.rotate_left(17)
}

/// Reads one sample's image, resizes it to `input_size` (bilinear, as `bevgraph predict`),
/// scales the camera, and moves the view `beta` metres forward when `beta > 0`.
///
/// # Errors
/// [`LoaderError::Image`] for an unreadable image.
pub fn prepare_sample(
    dataset: &Dataset,
    record: &SampleRecord,
    input_size: [usize; 2],
    beta: f64,
) -> Result<PreparedSample, LoaderError> {
    let path = dataset.image_path(record);
    let image_err = |message: String| LoaderError::Image {
        path: path.clone(),
        token: record.token.clone(),
        message,
    };
    let img = dataset::read_image(&path).map_err(|e| {
        image_err(match e {
            dataset::DataError::Image { message, .. } => message,
            other => other.to_string(),
        })
    })?;
    let [h, w] = input_size;
    let (hu, wu) = (
        u32::try_from(h).map_err(|e| image_err(e.to_string()))?,
        u32::try_from(w).map_err(|e| image_err(e.to_string()))?,
    );
    let resized = dataset::input_image(&img, wu, hu).into_owned();
    let camera = record.camera.resized_to(wu, hu);
    let (image, scene) = if beta > 0.0 {
        let fit: Parametrisation = dataset.meta.bezier.parametrisation.into();
        (
            dataset::augment::shift_image(&resized, &camera, record.camera_height, beta),
            dataset::augment::shift_scene(&record.scene, &dataset.roi(), &camera, beta, fit),
        )
    } else {
        (resized, record.scene.clone())
    };
    Ok(PreparedSample {
        pixels: dataset::chw_pixels(&image),
        camera: SampleCamera {
            camera,
            height: record.camera_height,
            left_hand_traffic: record.left_hand_traffic,
        },
        scene,
        beta,
    })
}

/// Builds the batch of `step` (see the module doc).
///
/// # Errors
/// [`LoaderError`] for an unreadable image or ground truth that does not fit the model.
pub fn build_batch(
    dataset: &Dataset,
    train: &[usize],
    settings: &LoaderSettings,
    step: u64,
) -> Result<HostBatch, LoaderError> {
    let positions = step_positions(train.len(), settings.batch_size, settings.seed, step);
    let roi: Roi = dataset.roi();
    let [h, w] = settings.input_size;
    let mut batch = HostBatch {
        step,
        indices: Vec::with_capacity(positions.len()),
        pixels: Vec::with_capacity(positions.len() * 3 * h * w),
        cameras: Vec::with_capacity(positions.len()),
        targets: Vec::with_capacity(positions.len()),
        input_size: settings.input_size,
    };
    for (k, &pos) in positions.iter().enumerate() {
        let index = train[pos];
        let record = &dataset.samples[index];
        let stream = step * settings.batch_size as u64 + k as u64;
        let mut rng = Rng::new(mix(settings.seed, stream));
        let a = &settings.augment;
        let beta = if a.probability > 0.0 && rng.uniform() < a.probability {
            rng.range(a.beta[0], a.beta[1])
        } else {
            0.0
        };
        let s = prepare_sample(dataset, record, settings.input_size, beta)?;
        let targets =
            SampleTargets::from_scene(&s.scene, &roi, &settings.classes, settings.num_control)
                .map_err(|e| LoaderError::Targets {
                    path: dataset.dir.join(dataset::SAMPLES_FILE),
                    message: e.to_string(),
                })?;
        batch.indices.push(index);
        batch.pixels.extend_from_slice(&s.pixels);
        batch.cameras.push(s.camera);
        batch.targets.push(targets);
    }
    Ok(batch)
}

/// The multi-threaded loader of steps `first..end` (see the module doc).
pub struct Loader {
    receivers: Vec<Receiver<Result<HostBatch, LoaderError>>>,
    workers: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    next: u64,
    first: u64,
    end: u64,
}

impl Loader {
    /// Starts the workers for steps `first..end` over the train samples `train` (indices
    /// into `dataset.samples`).
    pub fn start(
        dataset: Arc<Dataset>,
        train: Arc<Vec<usize>>,
        settings: LoaderSettings,
        first: u64,
        end: u64,
    ) -> Self {
        let threads = settings.threads.max(1);
        let stop = Arc::new(AtomicBool::new(false));
        let mut receivers = Vec::with_capacity(threads);
        let mut workers = Vec::with_capacity(threads);
        for w in 0..threads as u64 {
            let (tx, rx): (SyncSender<_>, _) = sync_channel(settings.prefetch.max(1));
            let (dataset, train, settings, stop) = (
                dataset.clone(),
                train.clone(),
                settings.clone(),
                stop.clone(),
            );
            let spawned = std::thread::Builder::new()
                .name(format!("loader-{w}"))
                .spawn(move || {
                    let mut step = first + w;
                    while step < end && !stop.load(Ordering::Relaxed) {
                        let batch = build_batch(&dataset, &train, &settings, step);
                        let failed = batch.is_err();
                        if tx.send(batch).is_err() || failed {
                            return;
                        }
                        step += threads as u64;
                    }
                });
            if let Ok(handle) = spawned {
                receivers.push(rx);
                workers.push(handle);
            }
        }
        Loader {
            receivers,
            workers,
            stop,
            next: first,
            first,
            end,
        }
    }

    /// The next batch in step order; `None` after the last step.
    pub fn next_batch(&mut self) -> Option<Result<HostBatch, LoaderError>> {
        if self.next >= self.end {
            return None;
        }
        if self.receivers.is_empty() {
            return Some(Err(LoaderError::WorkerLost));
        }
        let k = ((self.next - self.first) % self.receivers.len() as u64) as usize;
        self.next += 1;
        Some(
            self.receivers[k]
                .recv()
                .unwrap_or(Err(LoaderError::WorkerLost)),
        )
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receivers unblocks workers waiting to send.
        self.receivers.clear();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epochs_are_permutations_and_steps_cross_them() {
        let n = 10;
        let mut e0 = epoch_order(n, 3, 0);
        assert_ne!(e0, epoch_order(n, 3, 1));
        assert_ne!(e0, epoch_order(n, 4, 0));
        e0.sort_unstable();
        assert_eq!(e0, (0..n).collect::<Vec<_>>());
        // batch 4: step 2 takes positions 8, 9 of epoch 0 and 0, 1 of epoch 1
        let s2 = step_positions(n, 4, 3, 2);
        let (a, b) = (epoch_order(n, 3, 0), epoch_order(n, 3, 1));
        assert_eq!(s2, vec![a[8], a[9], b[0], b[1]]);
        // every sample exactly once per epoch
        let mut seen: Vec<usize> = (0..5).flat_map(|s| step_positions(n, 2, 9, s)).collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..n).collect::<Vec<_>>());
        assert!(step_positions(0, 4, 0, 0).is_empty());
    }

    #[test]
    fn shards_cut_a_batch_in_order_without_empty_ones() {
        let [h, w] = [2, 3];
        let per_sample = 3 * h * w;
        let camera = geom::Pinhole {
            fx: 10.0,
            fy: 10.0,
            cx: 1.5,
            cy: 1.0,
            width: w as u32,
            height: h as u32,
        };
        let batch = |n: usize| HostBatch {
            step: 4,
            indices: (10..10 + n).collect(),
            pixels: (0..n * per_sample).map(|v| v as f32).collect(),
            cameras: (0..n)
                .map(|i| SampleCamera {
                    camera,
                    height: 1.0 + i as f64,
                    left_hand_traffic: i % 2 == 1,
                })
                .collect(),
            targets: (0..n)
                .map(|i| SampleTargets {
                    object_classes: vec![i],
                    ..SampleTargets::default()
                })
                .collect(),
            input_size: [h, w],
        };
        let b = batch(5);
        let shards = b.shards(2);
        assert_eq!(
            shards.iter().map(HostBatch::len).collect::<Vec<_>>(),
            [3, 2]
        );
        assert_eq!(shards[1].indices, [13, 14]);
        assert_eq!(shards[1].cameras, b.cameras[3..]);
        assert_eq!(shards[1].targets, b.targets[3..]);
        assert_eq!(shards[1].pixels, b.pixels[3 * per_sample..]);
        assert!(shards.iter().all(|s| s.step == 4 && s.input_size == [h, w]));
        let glued: Vec<f32> = shards.iter().flat_map(|s| s.pixels.clone()).collect();
        assert_eq!(glued, b.pixels);
        // More workers than samples: one sample each, no empty shard; one worker: the batch.
        assert_eq!(batch(2).shards(4).len(), 2);
        assert_eq!(b.shards(1)[0].indices, b.indices);
        assert_eq!(b.shards(5).iter().map(HostBatch::len).max(), Some(1));
    }
}
