//! The `prepare` driver that every real-data source shares: a [`PrepareSource`] turns
//! one of its samples into a [`PreparedSample`] (image file, camera, ground truth) or a
//! counted skip, and [`run_prepare`] writes them, in parallel, as the ONE dataset format
//! (the same `dataset.json`, `samples.jsonl`, `images/`, `masks/` that
//! [`DatasetWriter`](dataset::DatasetWriter) writes).
//!
//! A run is resumable. The keys are cut into chunks of [`PrepareOptions::chunk_size`];
//! each finished chunk leaves a part file in `OUT/.prepare/` (written atomically, like every
//! file here), so an interrupted run continues with the chunks that are missing. At the
//! end the parts are merged, in key order, into `samples.jsonl` and `dataset.json`, and the
//! [`PrepareSummary`] is saved as `OUT/prepare-summary.json`.
//!
//! ```text
//! OUT/
//!   dataset.json samples.jsonl images/ masks/    the dataset (docs/formats.md §2)
//!   prepare-summary.json                          PrepareSummary, written last
//!   .prepare/state.json                           what this run is: source, metadata,
//!                                                 key count and hash, chunk size, options
//!   .prepare/part-000042.jsonl                    chunk 42 (removed after the merge)
//! ```
//!
//! - A finished run (its `prepare-summary.json` exists and `state.json` matches) is not
//!   redone: [`run_prepare`] returns the saved summary.
//! - A run over a directory that holds a run of another source, other metadata, other keys
//!   or other options is refused (an error naming `.prepare/state.json`) unless
//!   [`PrepareOptions::restart`] is set, which removes that run's files first.
//! - A directory that holds a dataset not made by `prepare` is refused
//!   ([`DataError::Exists`]).
//! - An error of the source or a write error stops the run (the chunks finished so far
//!   stay); a skip ([`SampleOutcome::Skipped`]) is counted by its reason. Images that are
//!   missing or do not decode are skips too (reasons [`SKIP_IMAGE_MISSING`] and
//!   [`SKIP_IMAGE_CORRUPT`]).

use std::collections::{BTreeMap, BTreeSet};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use geom::{Mask, Pinhole};
use scene::{ClassList, Scene};
use serde::{Deserialize, Serialize};

use dataset::{
    Counts, DataError, DatasetMeta, GlobalPose, META_FILE, SAMPLES_FILE, Sample, SampleRecord,
    Split, count_splits, parse_record_line, store_sample, write_index,
};

/// The summary file written at the end of a run.
pub const SUMMARY_FILE: &str = "prepare-summary.json";
/// The directory of the run's state and part files.
pub const STATE_DIR: &str = ".prepare";
/// The state file, inside [`STATE_DIR`].
pub const STATE_FILE: &str = "state.json";
/// Skip reason: the sample's image file does not exist or cannot be read.
pub const SKIP_IMAGE_MISSING: &str = "image file missing or unreadable";
/// Skip reason: the sample's image file is not a PNG or JPEG that decodes.
pub const SKIP_IMAGE_CORRUPT: &str = "image does not decode";

/// Version of the state file's content; a change makes old runs "another run".
const STATE_VERSION: u32 = 1;

/// A source of samples for [`run_prepare`] (nuScenes, Argoverse 2, the synthetic world).
/// `prepare` is called from several threads at once.
pub trait PrepareSource: Sync {
    /// Short name of the source, e.g. `nuscenes` (recorded in the run's state).
    fn name(&self) -> &str;
    /// The dataset metadata (counts are filled in by the driver).
    fn meta(&self) -> DatasetMeta;
    /// Every sample's key, in the order the dataset lists them.
    fn sample_keys(&self) -> Vec<String>;
    /// Prepares one sample.
    ///
    /// # Errors
    /// Whatever stops the whole run (unreadable tables, a record pointing to a missing
    /// token...). A problem of this sample alone should be a [`SampleOutcome::Skipped`].
    fn prepare(&self, key: &str) -> Result<SampleOutcome, DataError>;
}

/// What became of one sample.
// One value per sample, moved once: boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum SampleOutcome {
    /// It goes into the dataset.
    Ready(PreparedSample),
    /// It does not, for `reason` (a short, fixed text: skips are counted by it).
    Skipped {
        /// The sample's key.
        key: String,
        /// Why.
        reason: String,
    },
}

/// A sample ready to be written.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedSample {
    /// The dataset token (letters, digits, `-`, `_`, `.`: it names files).
    pub token: String,
    /// Its split.
    pub split: Split,
    /// The camera image file (PNG or JPEG), copied into `images/`.
    pub image: PathBuf,
    /// The intrinsics and size of that image.
    pub camera: Pinhole,
    /// Camera height above the ground (metres).
    pub camera_height: f64,
    /// Camera pitch relative to the ground (radians, positive looks down).
    pub pitch: f64,
    /// Camera roll relative to the ground (radians).
    pub roll: f64,
    /// Whether traffic keeps left.
    pub left_hand_traffic: bool,
    /// Where the BEV frame lies in the source's global frame (the map's name and the
    /// BEV-to-map transform), when the source has poses.
    pub global: Option<GlobalPose>,
    /// The ground truth (metres, camera-aligned BEV frame).
    pub scene: Scene,
    /// The visibility mask on the dataset's grid, if the source has one.
    pub visibility: Option<Mask>,
}

/// How [`run_prepare`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PrepareOptions {
    /// Worker threads (at least 1).
    pub threads: usize,
    /// Samples per chunk (the unit of resumption), at least 1.
    pub chunk_size: usize,
    /// Decode every image fully (a truncated JPEG is then a skip); otherwise only the
    /// header is read (the size is always checked against the camera).
    pub verify_images: bool,
    /// Remove the files of a different earlier run in the output directory and start over.
    pub restart: bool,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        PrepareOptions {
            threads: 1,
            chunk_size: 64,
            verify_images: true,
            restart: false,
        }
    }
}

/// One skipped sample.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkippedSample {
    /// Its key.
    pub key: String,
    /// The reason (what skips are counted by).
    pub reason: String,
    /// Details (e.g. the decoder's message), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// What a run produced (saved as [`SUMMARY_FILE`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrepareSummary {
    /// The source's name.
    pub source: String,
    /// Samples written.
    pub samples: usize,
    /// Samples written per split.
    pub splits: Counts,
    /// Lanes (centerlines) over all samples.
    pub lanes: usize,
    /// Successor edges over all samples.
    pub edges: usize,
    /// Objects per class over all samples (every class of the dataset listed).
    pub objects: BTreeMap<String, usize>,
    /// Samples with a visibility mask.
    pub masks: usize,
    /// Samples skipped.
    pub skipped: usize,
    /// Skipped samples per reason.
    pub skipped_by_reason: BTreeMap<String, usize>,
    /// Every skipped sample, in key order.
    pub skipped_samples: Vec<SkippedSample>,
    /// This call found the run finished and did nothing (not saved).
    #[serde(skip)]
    pub already_done: bool,
    /// Chunks that an earlier, interrupted call had finished (not saved).
    #[serde(skip)]
    pub chunks_reused: usize,
    /// Chunks in the run (not saved).
    #[serde(skip)]
    pub chunks: usize,
}

impl PrepareSummary {
    fn new(source: &str, classes: &ClassList) -> Self {
        PrepareSummary {
            source: source.to_owned(),
            objects: classes.names().iter().map(|c| (c.clone(), 0)).collect(),
            ..PrepareSummary::default()
        }
    }

    fn add_record(&mut self, r: &SampleRecord) {
        self.samples += 1;
        self.lanes += r.scene.lanes.lanes.len();
        self.edges += r.scene.lanes.edges.len();
        self.masks += usize::from(r.scene.visibility.is_some());
        for o in &r.scene.objects {
            *self.objects.entry(o.class.clone()).or_insert(0) += 1;
        }
    }

    fn add_skip(&mut self, s: SkippedSample) {
        self.skipped += 1;
        *self.skipped_by_reason.entry(s.reason.clone()).or_insert(0) += 1;
        self.skipped_samples.push(s);
    }
}

/// The error for an output directory that holds another run: names the state file, what
/// differs, and the ways out.
fn other_run(state_path: &Path, what: &str) -> DataError {
    DataError::Invalid {
        path: state_path.to_path_buf(),
        line: None,
        column: None,
        field: String::new(),
        message: format!(
            "the output directory holds a prepare run with a different {what}; use a new directory, or restart (removes that run's dataset, images and masks)"
        ),
    }
}

/// `.prepare/state.json`: what a run is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState {
    state_version: u32,
    source: String,
    meta: DatasetMeta,
    keys: usize,
    keys_hash: String,
    chunk_size: usize,
    verify_images: bool,
}

impl RunState {
    fn differs_in(&self, o: &RunState) -> Option<&'static str> {
        if self.state_version != o.state_version {
            Some("state version")
        } else if self.source != o.source {
            Some("source")
        } else if self.meta != o.meta {
            Some("dataset metadata")
        } else if self.keys != o.keys || self.keys_hash != o.keys_hash {
            Some("list of sample keys")
        } else if self.chunk_size != o.chunk_size {
            Some("chunk size")
        } else if self.verify_images != o.verify_images {
            Some("image verification option")
        } else {
            None
        }
    }
}

/// FNV-1a (64 bits) over the keys, each followed by a newline: a fingerprint of the list.
fn keys_hash(keys: &[String]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for k in keys {
        for &b in k.as_bytes().iter().chain(b"\n") {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, DataError> {
    let text = std::fs::read_to_string(path).map_err(|error| DataError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    scene::json::from_str(&text).map_err(|e| DataError::Invalid {
        path: path.to_path_buf(),
        line: Some(e.line),
        column: Some(e.column),
        field: e.field,
        message: e.message,
    })
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), DataError> {
    scene::write_atomic(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(io::Error::other)?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

fn part_path(state_dir: &Path, chunk: usize) -> PathBuf {
    state_dir.join(format!("part-{chunk:06}.jsonl"))
}

fn remove_if_exists(path: &Path, dir: bool) -> Result<(), DataError> {
    let r = if dir {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    };
    match r {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(DataError::Write {
            path: path.to_path_buf(),
            error: e,
        }),
        _ => Ok(()),
    }
}

/// Removes everything a `prepare` run writes in `out`.
fn clear_run(out: &Path) -> Result<(), DataError> {
    for f in [SUMMARY_FILE, META_FILE, SAMPLES_FILE] {
        remove_if_exists(&out.join(f), false)?;
    }
    for d in ["images", "masks", STATE_DIR] {
        remove_if_exists(&out.join(d), true)?;
    }
    Ok(())
}

/// The `skipped` line of a part file.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SkipLine {
    skipped: SkippedSample,
}

/// Runs `source` into the dataset directory `out` (see the module doc for resumption).
/// `progress(done, total)` is called (from any thread) as samples finish, done counting
/// the samples of chunks finished earlier.
///
/// Zero threads or a zero chunk size count as 1.
///
/// # Errors
/// [`DataError::Invalid`] naming `.prepare/state.json` for a directory holding a
/// different run (without `restart`); [`DataError::Exists`] for a dataset not made by
/// `prepare`; [`DataError::BadSample`] for a key listed twice or a bad sample; the
/// source's first error; a write error.
pub fn run_prepare(
    source: &dyn PrepareSource,
    out: &Path,
    options: &PrepareOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<PrepareSummary, DataError> {
    let options = &PrepareOptions {
        threads: options.threads.max(1),
        chunk_size: options.chunk_size.max(1),
        ..*options
    };
    let meta = source.meta();
    let classes = meta.check(&out.join(META_FILE))?;
    let keys = unique_keys(source)?;
    let state = RunState {
        state_version: STATE_VERSION,
        source: source.name().to_owned(),
        meta: meta.clone(),
        keys: keys.len(),
        keys_hash: keys_hash(&keys),
        chunk_size: options.chunk_size,
        verify_images: options.verify_images,
    };
    let state_dir = out.join(STATE_DIR);
    if let Some(done) = start_or_resume(out, &state, options)? {
        return Ok(done);
    }
    let chunks: Vec<&[String]> = keys.chunks(options.chunk_size).collect();
    let pending: Vec<usize> = (0..chunks.len())
        .filter(|&c| !part_path(&state_dir, c).is_file())
        .collect();
    let run = ChunkRun {
        source,
        out,
        meta: &meta,
        classes: &classes,
        options,
        chunks: &chunks,
    };
    run.prepare(&pending, progress)?;
    let mut summary = PrepareSummary::new(source.name(), &classes);
    summary.chunks = chunks.len();
    summary.chunks_reused = chunks.len() - pending.len();
    let records = merge_parts(&state_dir, chunks.len(), out, &classes, &mut summary)?;
    summary.splits = count_splits(&records);
    let mut meta = meta;
    write_index(out, &mut meta, &records)?;
    write_json(&out.join(SUMMARY_FILE), &summary)?;
    remove_parts(&state_dir, chunks.len())?;
    Ok(summary)
}

/// The source's sample keys; a key listed twice is an error.
fn unique_keys(source: &dyn PrepareSource) -> Result<Vec<String>, DataError> {
    let keys = source.sample_keys();
    let mut seen = BTreeSet::new();
    for k in &keys {
        if !seen.insert(k.as_str()) {
            return Err(DataError::BadSample {
                token: k.clone(),
                message: format!("source {} lists this sample key twice", source.name()),
            });
        }
    }
    Ok(keys)
}

/// Compares `out`'s state file with the run `state` and decides: the summary of the same
/// run already finished (`Some`), or go on (`None`) after clearing a different run's files
/// (with `restart`), with the directories made and the state file written.
fn start_or_resume(
    out: &Path,
    state: &RunState,
    options: &PrepareOptions,
) -> Result<Option<PrepareSummary>, DataError> {
    let state_dir = out.join(STATE_DIR);
    let state_path = state_dir.join(STATE_FILE);
    let old: Option<RunState> = if state_path.is_file() {
        // An unreadable state file is another (unknown) run.
        read_json(&state_path).ok()
    } else {
        None
    };
    let has_dataset = out.join(META_FILE).exists() || out.join(SAMPLES_FILE).exists();
    match (&old, state_path.exists()) {
        (Some(o), _) => {
            if let Some(what) = o.differs_in(state) {
                if !options.restart {
                    return Err(other_run(&state_path, what));
                }
                clear_run(out)?;
            } else if out.join(SUMMARY_FILE).is_file() && has_dataset {
                let mut s: PrepareSummary = read_json(&out.join(SUMMARY_FILE))?;
                s.already_done = true;
                s.chunks = state.keys.div_ceil(options.chunk_size);
                s.chunks_reused = s.chunks;
                // A run killed after its summary, before its part files were removed.
                remove_parts(&state_dir, s.chunks)?;
                return Ok(Some(s));
            }
        }
        (None, true) => {
            if !options.restart {
                return Err(other_run(&state_path, "state (this file is unreadable)"));
            }
            clear_run(out)?;
        }
        (None, false) => {
            if has_dataset {
                return Err(DataError::Exists {
                    dir: out.to_path_buf(),
                    what: if out.join(META_FILE).exists() {
                        META_FILE
                    } else {
                        SAMPLES_FILE
                    },
                });
            }
        }
    }
    for d in [state_dir, out.join("images"), out.join("masks")] {
        std::fs::create_dir_all(&d).map_err(|error| DataError::Write { path: d, error })?;
    }
    write_json(&state_path, state)?;
    Ok(None)
}

/// What every chunk of a run shares.
struct ChunkRun<'a> {
    source: &'a dyn PrepareSource,
    out: &'a Path,
    meta: &'a DatasetMeta,
    classes: &'a ClassList,
    options: &'a PrepareOptions,
    chunks: &'a [&'a [String]],
}

impl ChunkRun<'_> {
    /// Prepares the `pending` chunks on `options.threads` threads, each into its part file.
    /// After a failure no new chunk starts; the error of the earliest failed chunk is
    /// returned, so the message does not depend on the thread count.
    fn prepare(
        &self,
        pending: &[usize],
        progress: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<(), DataError> {
        let state_dir = self.out.join(STATE_DIR);
        let total: usize = self.chunks.iter().map(|c| c.len()).sum();
        let done = AtomicUsize::new(
            (0..self.chunks.len())
                .filter(|c| !pending.contains(c))
                .map(|c| self.chunks[c].len())
                .sum(),
        );
        progress(done.load(Ordering::Relaxed), total);
        let next = AtomicUsize::new(0);
        let stop = AtomicBool::new(false);
        let first_error: Mutex<Option<(usize, DataError)>> = Mutex::new(None);
        let worker = || {
            loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&chunk) = pending.get(i) else {
                    return;
                };
                let result = self.chunk(self.chunks[chunk], &part_path(&state_dir, chunk), &|| {
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, total)
                });
                if let Err(e) = result {
                    stop.store(true, Ordering::Relaxed);
                    let mut slot = first_error.lock().unwrap_or_else(|p| p.into_inner());
                    if slot.as_ref().is_none_or(|(c, _)| chunk < *c) {
                        *slot = Some((chunk, e));
                    }
                    return;
                }
            }
        };
        let workers = self.options.threads.min(pending.len()).max(1);
        std::thread::scope(|s| {
            for _ in 1..workers {
                s.spawn(worker);
            }
            worker();
        });
        match first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
            Some((_, e)) => Err(e),
            None => Ok(()),
        }
    }

    /// Prepares the samples of one chunk and writes its part file.
    fn chunk(&self, keys: &[String], part: &Path, tick: &dyn Fn()) -> Result<(), DataError> {
        let mut lines = String::new();
        for key in keys {
            let skip = match self.source.prepare(key)? {
                SampleOutcome::Skipped { key, reason } => SkippedSample {
                    key,
                    reason,
                    detail: None,
                },
                SampleOutcome::Ready(p) => match self.write_sample(key, p)? {
                    Ok(record) => {
                        lines.push_str(&record.to_json_line());
                        lines.push('\n');
                        tick();
                        continue;
                    }
                    Err(skip) => skip,
                },
            };
            let line = serde_json::to_string(&SkipLine { skipped: skip }).map_err(|e| {
                DataError::Image {
                    path: part.to_path_buf(),
                    message: e.to_string(),
                }
            })?;
            lines.push_str(&line);
            lines.push('\n');
            tick();
        }
        scene::write_bytes_atomic(part, lines.as_bytes())?;
        Ok(())
    }

    /// Reads and checks the image of `p` and stores the sample; a missing or undecodable
    /// image is a skip.
    fn write_sample(
        &self,
        key: &str,
        p: PreparedSample,
    ) -> Result<Result<SampleRecord, SkippedSample>, DataError> {
        let skip = |reason: &str, detail: String| {
            Ok(Err(SkippedSample {
                key: key.to_owned(),
                reason: reason.to_owned(),
                detail: Some(detail),
            }))
        };
        let bytes = match std::fs::read(&p.image) {
            Ok(b) => b,
            Err(e) => return skip(SKIP_IMAGE_MISSING, format!("{}: {e}", p.image.display())),
        };
        let size = match image_size(&bytes, self.options.verify_images) {
            Ok(s) => s,
            Err(e) => return skip(SKIP_IMAGE_CORRUPT, format!("{}: {e}", p.image.display())),
        };
        if size != (p.camera.width, p.camera.height) {
            return Err(DataError::BadSample {
                token: p.token,
                message: format!(
                    "{} is {} x {} pixels, the camera says {} x {}",
                    p.image.display(),
                    size.0,
                    size.1,
                    p.camera.width,
                    p.camera.height
                ),
            });
        }
        let sample = Sample {
            token: p.token,
            split: p.split,
            camera: p.camera,
            camera_height: p.camera_height,
            pitch: p.pitch,
            roll: p.roll,
            left_hand_traffic: p.left_hand_traffic,
            global: p.global,
            scene: p.scene,
        };
        store_sample(
            self.out,
            self.meta,
            self.classes,
            sample,
            &bytes,
            p.visibility.as_ref(),
        )
        .map(Ok)
    }
}

/// Reads the part files of `chunks` chunks in key order into the dataset's records,
/// counting samples and skips into `summary`; two samples with one token are an error.
fn merge_parts(
    state_dir: &Path,
    chunks: usize,
    out: &Path,
    classes: &ClassList,
    summary: &mut PrepareSummary,
) -> Result<Vec<SampleRecord>, DataError> {
    let mut records: Vec<SampleRecord> = Vec::new();
    let mut tokens: BTreeMap<String, String> = BTreeMap::new();
    for c in 0..chunks {
        let path = part_path(state_dir, c);
        let text = std::fs::read_to_string(&path).map_err(|error| DataError::Read {
            path: path.clone(),
            error,
        })?;
        for (k, line) in text.lines().enumerate() {
            if line.starts_with("{\"skipped\":") {
                let s: SkipLine = serde_json::from_str(line).map_err(|e| DataError::Invalid {
                    path: path.clone(),
                    line: Some(k + 1),
                    column: Some(e.column()),
                    field: "skipped".into(),
                    message: e.to_string(),
                })?;
                summary.add_skip(s.skipped);
                continue;
            }
            let r = parse_record_line(line, &path, k + 1, out, classes)?;
            if let Some(first) = tokens.insert(r.token.clone(), path.display().to_string()) {
                return Err(DataError::BadSample {
                    token: r.token,
                    message: format!(
                        "two samples have this token (the first in {first}); the source must give unique tokens"
                    ),
                });
            }
            summary.add_record(&r);
            records.push(r);
        }
    }
    Ok(records)
}

/// Removes the part files of a run of `chunks` chunks (the merge has read them).
fn remove_parts(state_dir: &Path, chunks: usize) -> Result<(), DataError> {
    for c in 0..chunks {
        remove_if_exists(&part_path(state_dir, c), false)?;
    }
    Ok(())
}

/// The size of encoded PNG or JPEG bytes: from the header, or by decoding all of it.
fn image_size(bytes: &[u8], decode: bool) -> Result<(u32, u32), String> {
    let format = image::guess_format(bytes).map_err(|e| e.to_string())?;
    if !matches!(format, image::ImageFormat::Png | image::ImageFormat::Jpeg) {
        return Err(format!("expected a PNG or JPEG image, found {format:?}"));
    }
    if decode {
        let img = dataset::decode_camera_image(bytes)?;
        Ok((img.width(), img.height()))
    } else {
        image::ImageReader::with_format(io::Cursor::new(bytes), format)
            .into_dimensions()
            .map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataset::groundtruth::ground_truth;
    use dataset::{Dataset, DatasetWriter};
    use geom::{Parametrisation, Roi};
    use synth::worldgen::{WorldConfig, generate_world, sample_rng};

    /// A source of `n` generated worlds with tiny PNG "camera images" on disk; key `k3`
    /// fails while `fail_at` says so, key `k5` is a skip, `k6`'s image is garbage.
    struct Fake {
        images: PathBuf,
        n: usize,
        fail: AtomicBool,
        calls: AtomicUsize,
    }

    impl Fake {
        fn new(dir: &Path, n: usize) -> Fake {
            let images = dir.join("src");
            std::fs::create_dir_all(&images).expect("mkdir");
            let cfg = WorldConfig::default();
            for i in 0..n {
                let img = image::RgbImage::from_pixel(
                    cfg.image_width,
                    cfg.image_height,
                    image::Rgb([i as u8, 100, 30]),
                );
                img.save(images.join(format!("k{i}.png"))).expect("png");
            }
            std::fs::write(images.join("k6.png"), b"\x89PNG\r\n\x1a\nbroken").expect("write");
            Fake {
                images,
                n,
                fail: AtomicBool::new(false),
                calls: AtomicUsize::new(0),
            }
        }

        fn sample(&self, i: u64) -> (Sample, Option<Mask>) {
            let cfg = WorldConfig::default();
            let (w, rig) = generate_world(&mut sample_rng(3, i), &cfg);
            let g = ground_truth(
                &w,
                &rig,
                &Roi::default(),
                &ClassList::paper(),
                Parametrisation::ChordLength,
            );
            let split = if i % 3 == 1 { Split::Val } else { Split::Train };
            let s = Sample::from_rig(format!("t{i}"), split, &rig, w.left_hand_traffic, g.scene);
            (s, Some(g.visibility))
        }
    }

    impl PrepareSource for Fake {
        fn name(&self) -> &str {
            "fake"
        }
        fn meta(&self) -> DatasetMeta {
            DatasetMeta::new(
                "fake",
                "fake",
                &Roi::default(),
                &ClassList::paper(),
                Parametrisation::ChordLength,
            )
        }
        fn sample_keys(&self) -> Vec<String> {
            (0..self.n).map(|i| format!("k{i}")).collect()
        }
        fn prepare(&self, key: &str) -> Result<SampleOutcome, DataError> {
            self.calls.fetch_add(1, Ordering::Relaxed);
            let i: u64 = key[1..].parse().map_err(|_| DataError::BadSample {
                token: key.into(),
                message: "bad key".into(),
            })?;
            if i == 3 && self.fail.load(Ordering::Relaxed) {
                return Err(DataError::BadSample {
                    token: key.into(),
                    message: "injected failure".into(),
                });
            }
            if i == 5 {
                return Ok(SampleOutcome::Skipped {
                    key: key.into(),
                    reason: "no camera".into(),
                });
            }
            let (s, visibility) = self.sample(i);
            Ok(SampleOutcome::Ready(PreparedSample {
                token: s.token,
                split: s.split,
                image: self.images.join(format!("{key}.png")),
                camera: s.camera,
                camera_height: s.camera_height,
                pitch: s.pitch,
                roll: s.roll,
                left_hand_traffic: s.left_hand_traffic,
                global: s.global,
                scene: s.scene,
                visibility,
            }))
        }
    }

    fn opts(threads: usize, chunk_size: usize) -> PrepareOptions {
        PrepareOptions {
            threads,
            chunk_size,
            ..PrepareOptions::default()
        }
    }

    fn read(p: &Path) -> Vec<u8> {
        std::fs::read(p).expect("read")
    }

    #[test]
    fn writes_what_the_dataset_writer_writes_and_counts_skips() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let src = Fake::new(tmp.path(), 8);
        let out = tmp.path().join("out");
        let seen = AtomicUsize::new(0);
        let s = run_prepare(&src, &out, &opts(3, 2), &|d, t| {
            assert!(d <= t && t == 8);
            seen.fetch_max(d, Ordering::Relaxed);
        })
        .expect("prepare");
        assert_eq!(seen.load(Ordering::Relaxed), 8);
        assert_eq!(
            (s.samples, s.skipped, s.chunks, s.chunks_reused),
            (6, 2, 4, 0)
        );
        assert_eq!(s.skipped_by_reason["no camera"], 1);
        assert_eq!(s.skipped_by_reason[SKIP_IMAGE_CORRUPT], 1);
        assert_eq!(s.skipped_samples[0].key, "k5");
        assert_eq!(s.skipped_samples[1].key, "k6");
        let ds = Dataset::open(&out).expect("open");
        assert_eq!(ds.samples.len(), 6);
        assert_eq!(s.splits, ds.meta.counts);
        assert_eq!(
            s.lanes,
            ds.samples
                .iter()
                .map(|r| r.scene.lanes.len())
                .sum::<usize>()
        );
        assert!(s.lanes > 0 && s.edges > 0 && s.masks == 6);
        assert_eq!(s.objects.len(), 6);
        let saved: PrepareSummary = read_json(&out.join(SUMMARY_FILE)).expect("summary");
        assert_eq!(
            PrepareSummary {
                chunks: s.chunks,
                ..saved
            },
            s
        );
        // No part files are left.
        let left: Vec<_> = std::fs::read_dir(out.join(STATE_DIR))
            .expect("dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from(STATE_FILE)]);

        // The DatasetWriter, given the same samples, writes the same bytes.
        let direct = tmp.path().join("direct");
        let mut w = DatasetWriter::create(&direct, src.meta()).expect("create");
        for i in [0, 1, 2, 3, 4, 7] {
            let (sample, mask) = src.sample(i);
            let image = read(&src.images.join(format!("k{i}.png")));
            w.add(sample, &image, mask.as_ref()).expect("add");
        }
        w.finish().expect("finish");
        for f in [META_FILE, SAMPLES_FILE, "images/t7.png", "masks/t2.png"] {
            assert_eq!(read(&out.join(f)), read(&direct.join(f)), "{f}");
        }
    }

    #[test]
    fn an_interrupted_run_resumes_and_a_finished_one_is_not_redone() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let src = Fake::new(tmp.path(), 8);
        let reference = tmp.path().join("reference");
        run_prepare(&src, &reference, &opts(1, 2), &|_, _| {}).expect("reference");

        let out = tmp.path().join("out");
        src.fail.store(true, Ordering::Relaxed);
        let e = run_prepare(&src, &out, &opts(2, 2), &|_, _| {}).expect_err("fails");
        assert!(e.to_string().contains("injected failure"), "{e}");
        assert!(!out.join(META_FILE).exists());
        assert!(part_path(&out.join(STATE_DIR), 0).is_file());

        src.fail.store(false, Ordering::Relaxed);
        let first_done = AtomicUsize::new(usize::MAX);
        let s = run_prepare(&src, &out, &opts(2, 2), &|d, _| {
            let _ =
                first_done.compare_exchange(usize::MAX, d, Ordering::Relaxed, Ordering::Relaxed);
        })
        .expect("resume");
        assert!(s.chunks_reused >= 1 && !s.already_done, "{s:?}");
        assert_eq!(first_done.load(Ordering::Relaxed), 2 * s.chunks_reused);
        for f in [META_FILE, SAMPLES_FILE, SUMMARY_FILE] {
            assert_eq!(read(&out.join(f)), read(&reference.join(f)), "{f}");
        }

        let calls = src.calls.load(Ordering::Relaxed);
        let again = run_prepare(&src, &out, &opts(2, 2), &|_, _| {}).expect("again");
        assert!(again.already_done);
        assert_eq!(src.calls.load(Ordering::Relaxed), calls, "nothing redone");
        assert_eq!(again.samples, s.samples);
    }

    /// Regression (found by crates/cli/tests/kill.rs): a run killed after its summary,
    /// before it removed its part files, left them for good: the next run found the run
    /// finished and returned.
    #[test]
    fn a_finished_run_removes_the_part_files_a_kill_left() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let src = Fake::new(tmp.path(), 4);
        let out = tmp.path().join("out");
        run_prepare(&src, &out, &opts(1, 2), &|_, _| {}).expect("first");
        let part = part_path(&out.join(STATE_DIR), 1);
        std::fs::write(&part, "{}\n").expect("a part file left by a kill");
        let again = run_prepare(&src, &out, &opts(1, 2), &|_, _| {}).expect("again");
        assert!(again.already_done);
        assert!(!part.exists(), "the part file is still there");
    }

    #[test]
    fn another_run_is_refused_unless_restarted() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let src = Fake::new(tmp.path(), 4);
        let out = tmp.path().join("out");
        run_prepare(&src, &out, &opts(1, 2), &|_, _| {}).expect("first");
        let e = run_prepare(&src, &out, &opts(1, 3), &|_, _| {}).expect_err("other");
        let state = out.join(STATE_DIR).join(STATE_FILE);
        assert!(
            e.to_string().starts_with(&format!(
                "{}: the output directory holds a prepare run with a different chunk size",
                state.display()
            )),
            "{e}"
        );
        let restarted = PrepareOptions {
            restart: true,
            ..opts(1, 3)
        };
        let s = run_prepare(&src, &out, &restarted, &|_, _| {}).expect("restart");
        assert!(!s.already_done && s.chunks == 2);
        Dataset::open(&out).expect("open");

        // A dataset that prepare did not make is left alone.
        let synth = tmp.path().join("synth");
        DatasetWriter::create(&synth, src.meta())
            .expect("create")
            .finish()
            .expect("finish");
        let e = run_prepare(&src, &synth, &restarted, &|_, _| {}).expect_err("exists");
        assert!(matches!(e, DataError::Exists { .. }), "{e}");
    }

    #[test]
    fn thread_counts_give_the_same_bytes_and_a_missing_image_is_a_skip() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let src = Fake::new(tmp.path(), 8);
        std::fs::remove_file(src.images.join("k2.png")).expect("rm");
        let a = tmp.path().join("a");
        let b = tmp.path().join("b");
        let sa = run_prepare(&src, &a, &opts(1, 3), &|_, _| {}).expect("a");
        let sb = run_prepare(&src, &b, &opts(4, 3), &|_, _| {}).expect("b");
        assert_eq!(sa, sb);
        assert_eq!(sa.skipped_by_reason[SKIP_IMAGE_MISSING], 1);
        for f in [META_FILE, SAMPLES_FILE, SUMMARY_FILE] {
            assert_eq!(read(&a.join(f)), read(&b.join(f)), "{f}");
        }
    }
}
