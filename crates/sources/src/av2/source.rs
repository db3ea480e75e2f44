//! [`Av2Source`]: the logs under a dataroot as samples for the `prepare` driver.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, Weak};

use super::feather::invalid;
use super::log::{Av2Log, POSES_FILE};
use super::{AV2_GT_VERSION, Av2Options, CATEGORY_CLASSES, FRONT_CAMERA};
use crate::prepare::{PrepareSource, PreparedSample, SampleOutcome};
use dataset::{DataError, DatasetMeta, GeneratorMeta, GlobalPose, Split};

/// Skip reason: the image on disk is not the camera's size or a resized copy of it.
pub const SKIP_IMAGE_ASPECT: &str = "image size is not the camera's (nor a resized copy of it)";

/// Logs kept loaded at once (the driver works through the keys in order, so a few suffice).
const RECENT_LOGS: usize = 8;

/// A log found under the dataroot, and its frames.
#[derive(Debug)]
struct LogEntry {
    dir: PathBuf,
    id: String,
    split: Split,
    /// Frame timestamps (ns), increasing, and their image files.
    frames: Vec<(i64, PathBuf)>,
    /// The loaded log while some thread (or the recent list) holds it.
    loaded: Mutex<Weak<Av2Log>>,
}

/// The Argoverse 2 sensor logs under a dataroot, one sample per front-camera image (see
/// the [module docs](super)). Logs are read when a sample needs them and kept while in use.
#[derive(Debug)]
pub struct Av2Source {
    root: PathBuf,
    options: Av2Options,
    logs: Vec<LogEntry>,
    /// Token -> (log, frame index).
    keys: HashMap<String, (usize, usize)>,
    /// The tokens in order: logs in path order, frames by time.
    order: Vec<String>,
    recent: Mutex<VecDeque<Arc<Av2Log>>>,
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let read_err = |error| DataError::Read {
        path: dir.to_path_buf(),
        error,
    };
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(read_err)? {
        out.push(e.map_err(read_err)?.path());
    }
    out.sort();
    Ok(out)
}

fn is_log(dir: &Path) -> bool {
    dir.join(POSES_FILE).is_file()
}

/// The log directories at `root`, one level below or two levels below, in path order.
fn find_logs(root: &Path) -> Result<Vec<PathBuf>, DataError> {
    if is_log(root) {
        return Ok(vec![root.to_path_buf()]);
    }
    let mut logs = Vec::new();
    for child in read_dir_sorted(root)? {
        if !child.is_dir() {
            continue;
        }
        if is_log(&child) {
            logs.push(child);
            continue;
        }
        for grandchild in read_dir_sorted(&child)? {
            if grandchild.is_dir() && is_log(&grandchild) {
                logs.push(grandchild);
            }
        }
    }
    if logs.is_empty() {
        return Err(invalid(
            root,
            "",
            format!(
                "expected Argoverse 2 sensor logs (directories with {POSES_FILE}) here, in \
                 its sub-directories (train/, val/, test/) or one level below, found none"
            ),
        ));
    }
    Ok(logs)
}

/// The frames of a log: `sensors/cameras/ring_front_center/<timestamp_ns>.jpg`, by time.
/// A log without that directory has no frames.
fn find_frames(log_dir: &Path) -> Result<Vec<(i64, PathBuf)>, DataError> {
    let dir = camera_dir(log_dir);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut frames = Vec::new();
    for p in read_dir_sorted(&dir)? {
        if p.extension().and_then(|e| e.to_str()) != Some("jpg") {
            continue;
        }
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let ts = stem
            .parse::<i64>()
            .map_err(|_| invalid(&p, "", "expected an image named <timestamp_ns>.jpg"))?;
        frames.push((ts, p));
    }
    frames.sort();
    if let Some(w) = frames.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(invalid(
            &w[1].1,
            "",
            format!(
                "a second image of the timestamp {} (also {})",
                w[0].0,
                w[0].1.display()
            ),
        ));
    }
    Ok(frames)
}

fn camera_dir(log_dir: &Path) -> PathBuf {
    log_dir.join("sensors").join("cameras").join(FRONT_CAMERA)
}

impl Av2Source {
    /// Finds the logs and frames under `dataroot` (nothing else is read yet).
    ///
    /// # Errors
    /// An unreadable directory, no log at all, a camera image not named by a timestamp.
    pub fn open(dataroot: &Path, options: Av2Options) -> Result<Av2Source, DataError> {
        let mut logs = Vec::new();
        let mut keys = HashMap::new();
        let mut order = Vec::new();
        for dir in find_logs(dataroot)? {
            let id = dir
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_owned();
            let frames = find_frames(&dir)?;
            for (k, (ts, _)) in frames.iter().enumerate() {
                let token = format!("{id}_{ts}");
                if keys.insert(token.clone(), (logs.len(), k)).is_some() {
                    return Err(invalid(
                        &dir,
                        "",
                        format!("log {id} is found twice under {}", dataroot.display()),
                    ));
                }
                order.push(token);
            }
            logs.push(LogEntry {
                split: super::log::split_of(&dir),
                dir,
                id,
                frames,
                loaded: Mutex::new(Weak::new()),
            });
        }
        Ok(Av2Source {
            root: dataroot.to_path_buf(),
            options,
            logs,
            keys,
            order,
            recent: Mutex::new(VecDeque::new()),
        })
    }

    /// The dataroot.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The options.
    pub fn options(&self) -> &Av2Options {
        &self.options
    }

    /// Number of logs found.
    pub fn log_count(&self) -> usize {
        self.logs.len()
    }

    /// Each log's id, split and number of frames, in order.
    pub fn logs(&self) -> impl Iterator<Item = (&str, Split, usize)> {
        self.logs
            .iter()
            .map(|l| (l.id.as_str(), l.split, l.frames.len()))
    }

    /// The log with index `i`, read now or shared with the threads that use it.
    fn log(&self, i: usize) -> Result<Arc<Av2Log>, DataError> {
        let entry = &self.logs[i];
        // A poisoned lock only means another thread panicked while holding it; the Weak
        // inside is still valid.
        let mut slot = entry.loaded.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(log) = slot.upgrade() {
            return Ok(log);
        }
        let log = Arc::new(Av2Log::read(&entry.dir)?);
        *slot = Arc::downgrade(&log);
        drop(slot);
        let mut recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        recent.push_back(log.clone());
        while recent.len() > RECENT_LOGS {
            recent.pop_front();
        }
        Ok(log)
    }

    /// The image file of a frame.
    pub fn image_path(&self, key: &str) -> Option<&Path> {
        let &(li, k) = self.keys.get(key)?;
        Some(&self.logs[li].frames[k].1)
    }
}

/// The camera for the image at `path`: the calibrated one when the image has its size, or
/// the calibrated one scaled to a resized copy (same aspect ratio, to the pixel). `None`
/// when the image's size is neither; `Some(calibrated)` when its header cannot be read
/// (the driver then skips it as a missing or corrupt image).
fn camera_for_image(path: &Path, calibrated: geom::Pinhole) -> Option<geom::Pinhole> {
    let size = image::ImageReader::open(path)
        .ok()
        .and_then(|r| r.with_guessed_format().ok())
        .and_then(|r| r.into_dimensions().ok());
    let Some((w, h)) = size else {
        return Some(calibrated);
    };
    if (w, h) == (calibrated.width, calibrated.height) {
        return Some(calibrated);
    }
    let sx = f64::from(w) / f64::from(calibrated.width);
    let sy = f64::from(h) / f64::from(calibrated.height);
    let scaled = calibrated.scaled(sx, sy);
    // A resized copy keeps the aspect ratio: each side is the other's scale, rounded.
    let same_aspect = (f64::from(calibrated.height) * sx - f64::from(h)).abs() <= 1.0
        && (f64::from(calibrated.width) * sy - f64::from(w)).abs() <= 1.0;
    (same_aspect && (scaled.width, scaled.height) == (w, h)).then_some(scaled)
}

impl PrepareSource for Av2Source {
    fn name(&self) -> &str {
        "av2"
    }

    fn meta(&self) -> DatasetMeta {
        let o = &self.options;
        let mut meta = DatasetMeta::new("av2", "av2", &o.roi, &o.classes, o.fit);
        meta.generator = Some(GeneratorMeta {
            name: "bevgraph-av2".into(),
            version: AV2_GT_VERSION,
            config: serde_json::json!({
                "camera": FRONT_CAMERA,
                "centerline_points": super::map::CENTERLINE_POINTS,
                "bike_lanes": o.bike_lanes,
                "max_sweep_gap_ns": o.max_sweep_gap_ns,
                "category_classes": CATEGORY_CLASSES
                    .iter()
                    .map(|(c, k)| [*c, *k])
                    .collect::<Vec<_>>(),
            }),
        });
        meta
    }

    fn sample_keys(&self) -> Vec<String> {
        self.order.clone()
    }

    fn prepare(&self, key: &str) -> Result<SampleOutcome, DataError> {
        let &(li, k) = self.keys.get(key).ok_or_else(|| {
            invalid(
                &self.root,
                "",
                format!("no front-camera frame with the token {key:?}"),
            )
        })?;
        let (ts, image) = &self.logs[li].frames[k];
        let log = self.log(li)?;
        let skipped = |reason: &str| {
            Ok(SampleOutcome::Skipped {
                key: key.to_owned(),
                reason: reason.to_owned(),
            })
        };
        let gt = match log.ground_truth(*ts, &self.options) {
            Ok(gt) => gt,
            Err(reason) => return skipped(reason),
        };
        let Some(camera) = camera_for_image(image, log.camera.intrinsics) else {
            return skipped(SKIP_IMAGE_ASPECT);
        };
        let (pitch, roll) = log.camera.pitch_roll();
        // The lidar's occlusion where the log has its sweeps, else the FOV alone.
        let visibility = match log.lidar_visibility(*ts, &self.options)? {
            Some(v) => v.mask,
            None => gt.visibility,
        };
        let mut scene = gt.scene;
        scene.token = key.to_owned();
        Ok(SampleOutcome::Ready(PreparedSample {
            token: key.to_owned(),
            split: self.logs[li].split,
            image: image.clone(),
            camera,
            camera_height: log.camera.height(),
            pitch,
            roll,
            left_hand_traffic: false,
            global: log.bev_to_city(*ts).map(|bev_to_map| GlobalPose {
                map: log.city.clone(),
                bev_to_map,
            }),
            scene,
            visibility: Some(visibility),
        }))
    }
}
