//! The dataset directory (docs/formats.md §2): one format for every source.
//!
//! ```text
//! DIR/
//!   dataset.json     DatasetMeta: name, format version, ROI, grid, classes, source,
//!                    generator (name, version, config), seed, Bezier fit, counts per split
//!   samples.jsonl    one SampleRecord per line
//!   images/          the camera images (JPEG or PNG), named after the sample token
//!   masks/           visibility masks: PNG, 8-bit grey, grid cols wide x rows high
//!                    (200 x 196), 255 = visible, 0 = not; row 0 is the far edge
//! ```
//!
//! A line of `samples.jsonl` (wrapped here):
//!
//! ```json
//! {"token":"s7-000042","split":"train","image":"images/s7-000042.jpg",
//!  "camera":{"fx":633.2,"fy":633.2,"cx":401.3,"cy":222.8,"width":800,"height":448},
//!  "camera_height":1.62,"pitch":0.0123,"roll":-0.0041,"left_hand_traffic":false,
//!  "scene":{"token":"s7-000042","lanes":[{"points":[[1.8,1.0],[1.9,25.0],[2.1,49.0]]}],
//!           "edges":[],"objects":[{"class":"car","center":[-1.9,18.2],"length":4.4,
//!           "width":1.8,"yaw":1.56}],"visibility":"masks/s7-000042.png"}}
//! ```
//!
//! - `camera`: the pinhole intrinsics of the image as stored (pixels); `camera_height` the
//!   camera's height above the ground (metres); `pitch` (positive looks down) and `roll`
//!   (radians) relative to the ground plane.
//! - `global` (optional; real sources write it, synthetic samples have none): where the
//!   BEV frame lies in the dataset's global frame, `{"map":"boston-seaport",
//!   "bev_to_map":[[a,b,c],[d,e,f]]}`: the map's name (a nuScenes location, an Argoverse 2
//!   city) and the affine map `[X, Y] = M [x, z, 1]` of BEV metres onto its ground plane
//!   ([`GlobalPose`]; `bevgraph export-map --global` uses it).
//! - `scene`: the ground truth in the scene JSON format (metres, camera-aligned BEV frame);
//!   its `token` equals the record's, and its `visibility` is the mask's path relative to
//!   the dataset directory (the scene format's rule: relative to the file's directory).
//!
//! [`DatasetWriter`] writes a dataset (every file atomically: temporary file and rename);
//! [`Dataset::open`] reads one and validates every line, with errors that name the file,
//! the line and the field.

use std::collections::BTreeMap;
use std::io::{self, Write};
use std::path::{Component, Path, PathBuf};

use geom::{BevToMap, Mask, Parametrisation, Pinhole, Roi};
use scene::{ClassList, ReadOptions, Scene, SceneError, Source};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use synth::world::CameraRig;

/// The dataset format version written and read by this crate.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the metadata file.
pub const META_FILE: &str = "dataset.json";
/// Name of the samples file.
pub const SAMPLES_FILE: &str = "samples.jsonl";

/// Everything that can go wrong reading or writing a dataset. Messages name the file, and
/// for content errors the line and the field.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file could not be read.
    #[error("{}: cannot read: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: io::Error,
    },
    /// A file or directory could not be written.
    #[error("{}: cannot write: {error}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: io::Error,
    },
    /// A file's content breaks the format.
    #[error("{}", located(path, *line, *column, field, message))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line, where it applies.
        line: Option<usize>,
        /// 1-based column, where the JSON parser knows it.
        column: Option<usize>,
        /// The offending field, e.g. `camera.fx` or `scene.lanes[2].points`; empty for the
        /// whole line or file.
        field: String,
        /// What was expected and what was found.
        message: String,
    },
    /// The directory given to the writer already holds a dataset.
    #[error("{}: already holds a dataset ({} exists); choose a new or empty directory", dir.display(), what)]
    Exists {
        /// The directory.
        dir: PathBuf,
        /// The file found.
        what: &'static str,
    },
    /// A sample handed to the writer breaks a rule; nothing of it was written.
    #[error("sample {token:?}: {message}; nothing written")]
    BadSample {
        /// Its token.
        token: String,
        /// The broken rule.
        message: String,
    },
    /// An image could not be encoded or decoded.
    #[error("{}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Writing through the scene crate failed (atomic writes).
    #[error(transparent)]
    Scene(#[from] SceneError),
}

/// A [`DataError::Invalid`] about a file as a whole (no line or column).
pub fn invalid(path: &Path, field: impl Into<String>, message: impl Into<String>) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        line: None,
        column: None,
        field: field.into(),
        message: message.into(),
    }
}

fn located(
    path: &Path,
    line: Option<usize>,
    column: Option<usize>,
    field: &str,
    message: &str,
) -> String {
    let mut s = path.display().to_string();
    if let Some(l) = line {
        s.push_str(&format!(":{l}"));
        if let Some(c) = column {
            s.push_str(&format!(":{c}"));
        }
    }
    if field.is_empty() {
        format!("{s}: {message}")
    } else {
        format!("{s}: {field}: {message}")
    }
}

/// The region of interest as stored (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiMeta {
    /// Left edge.
    pub x_min: f64,
    /// Right edge.
    pub x_max: f64,
    /// Near edge.
    pub z_min: f64,
    /// Far edge.
    pub z_max: f64,
}

/// The grid size as stored (derived from the ROI and resolution; checked on reading).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridMeta {
    /// Rows (196 by default).
    pub rows: usize,
    /// Columns (200 by default).
    pub cols: usize,
}

/// How the curve parameters of the GT fit were chosen ([`Parametrisation`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitMeta {
    /// Chord length along the travel-ordered points (our default).
    ChordLength,
    /// `t_i = i / (m - 1)`: the reference code's.
    UniformIndex,
}

impl From<Parametrisation> for FitMeta {
    fn from(p: Parametrisation) -> Self {
        match p {
            Parametrisation::ChordLength => FitMeta::ChordLength,
            Parametrisation::UniformIndex => FitMeta::UniformIndex,
        }
    }
}

impl From<FitMeta> for Parametrisation {
    fn from(p: FitMeta) -> Self {
        match p {
            FitMeta::ChordLength => Parametrisation::ChordLength,
            FitMeta::UniformIndex => Parametrisation::UniformIndex,
        }
    }
}

/// The lane-curve representation of the ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BezierMeta {
    /// Control points per lane (3 in the paper).
    pub control_points: usize,
    /// The parametrisation of the least-squares fit.
    pub parametrisation: FitMeta,
}

/// Which program made the data, and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorMeta {
    /// Program name, e.g. `bevgraph-worldgen`.
    pub name: String,
    /// Its version (for the synthetic world: [`synth::worldgen::GENERATOR_VERSION`]).
    pub version: u32,
    /// Its resolved configuration (for the synthetic world: the `WorldConfig`).
    pub config: Value,
}

/// Samples per split.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    /// Training samples.
    pub train: usize,
    /// Validation samples.
    pub val: usize,
    /// Samples in neither split.
    pub unassigned: usize,
}

/// `dataset.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetMeta {
    /// Dataset name.
    pub name: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Where the data come from: `synthetic`, `nuscenes`, `av2`.
    pub source: String,
    /// The BEV region of interest (metres).
    pub roi: RoiMeta,
    /// Grid resolution (metres per cell).
    pub resolution: f64,
    /// Grid size.
    pub grid: GridMeta,
    /// The object classes, in order.
    pub classes: Vec<String>,
    /// Lane curves.
    pub bezier: BezierMeta,
    /// The generator, for generated data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<GeneratorMeta>,
    /// The seed, for generated data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Samples per split (filled in by [`DatasetWriter::finish`]).
    #[serde(default)]
    pub counts: Counts,
}

impl DatasetMeta {
    /// Metadata for a dataset on `roi` with `classes`, 3 control points fitted under `fit`,
    /// no generator and no seed, zero counts.
    pub fn new(
        name: impl Into<String>,
        source: impl Into<String>,
        roi: &Roi,
        classes: &ClassList,
        fit: Parametrisation,
    ) -> Self {
        DatasetMeta {
            name: name.into(),
            format_version: FORMAT_VERSION,
            source: source.into(),
            roi: RoiMeta {
                x_min: roi.x_min,
                x_max: roi.x_max,
                z_min: roi.z_min,
                z_max: roi.z_max,
            },
            resolution: roi.resolution,
            grid: GridMeta {
                rows: roi.rows(),
                cols: roi.cols(),
            },
            classes: classes.names().to_vec(),
            bezier: BezierMeta {
                control_points: crate::groundtruth::N_CONTROL,
                parametrisation: fit.into(),
            },
            generator: None,
            seed: None,
            counts: Counts::default(),
        }
    }

    /// The ROI as a geometry type.
    pub fn roi(&self) -> Roi {
        Roi {
            x_min: self.roi.x_min,
            x_max: self.roi.x_max,
            z_min: self.roi.z_min,
            z_max: self.roi.z_max,
            resolution: self.resolution,
        }
    }

    /// Checks the rules that serde cannot: version, ROI, grid, classes, control points.
    /// Errors name `path` and the field.
    pub fn check(&self, path: &Path) -> Result<ClassList, DataError> {
        let bad = |field: &str, message: String| DataError::Invalid {
            path: path.to_path_buf(),
            line: None,
            column: None,
            field: field.to_owned(),
            message,
        };
        if self.format_version != FORMAT_VERSION {
            return Err(bad(
                "format_version",
                format!(
                    "unsupported format version {} (this program reads version {FORMAT_VERSION})",
                    self.format_version
                ),
            ));
        }
        let roi = self.roi();
        roi.validate().map_err(|e| bad("roi", e.to_string()))?;
        if self.grid.rows != roi.rows() || self.grid.cols != roi.cols() {
            return Err(bad(
                "grid",
                format!(
                    "expected {} rows x {} cols for the ROI at {} m, found {} x {}",
                    roi.rows(),
                    roi.cols(),
                    roi.resolution,
                    self.grid.rows,
                    self.grid.cols
                ),
            ));
        }
        if self.bezier.control_points < 2 {
            return Err(bad(
                "bezier.control_points",
                format!(
                    "expected at least 2 control points, found {}",
                    self.bezier.control_points
                ),
            ));
        }
        if self.name.trim().is_empty() {
            return Err(bad("name", "expected a non-empty name".into()));
        }
        ClassList::new(self.classes.clone()).map_err(|e| bad("classes", e.to_string()))
    }
}

/// Which split a sample belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Val,
    /// Neither (docs/protocol.md §4.8).
    Unassigned,
}

impl Split {
    /// The name in files: `train`, `val`, `unassigned`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Unassigned => "unassigned",
        }
    }

    /// The split named `s` (`train`, `val`, `unassigned`).
    pub fn parse(s: &str) -> Option<Split> {
        match s {
            "train" => Some(Split::Train),
            "val" => Some(Split::Val),
            "unassigned" => Some(Split::Unassigned),
            _ => None,
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;

    fn from_str(s: &str) -> Result<Split, String> {
        Split::parse(s)
            .ok_or_else(|| format!("unknown split {s:?}: expected train, val or unassigned"))
    }
}

/// The split of sample `index` when a fraction `val_fraction` goes to validation: evenly
/// spread and exact (of the first `n` samples, `floor(n * val_fraction)` are `val`), the
/// same for every seed and every order of generation.
pub fn split_for(index: u64, val_fraction: f64) -> Split {
    let f = val_fraction.clamp(0.0, 1.0);
    let before = (index as f64 * f).floor();
    let after = ((index + 1) as f64 * f).floor();
    if after > before {
        Split::Val
    } else {
        Split::Train
    }
}

/// A sample to add to a dataset (the writer stores the files and fills in the paths).
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Identifier: non-empty, letters, digits, `-`, `_` and `.` only (it names files).
    pub token: String,
    /// Its split.
    pub split: Split,
    /// Intrinsics and size of the image.
    pub camera: Pinhole,
    /// Camera height above the ground (metres).
    pub camera_height: f64,
    /// Camera pitch (radians, positive looks down).
    pub pitch: f64,
    /// Camera roll (radians).
    pub roll: f64,
    /// Whether traffic keeps left.
    pub left_hand_traffic: bool,
    /// Where the BEV frame lies in the source's global frame, when the source knows.
    pub global: Option<GlobalPose>,
    /// The ground truth; its token is set to the sample's, its visibility by the writer.
    pub scene: Scene,
}

/// Where a sample's BEV frame lies in its dataset's global frame (`global` in
/// `samples.jsonl`).
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalPose {
    /// The map the global frame belongs to: a nuScenes location (`boston-seaport`), an
    /// Argoverse 2 city (`PIT`).
    pub map: String,
    /// BEV metres onto the map's ground plane (X east, Y north, metres).
    pub bev_to_map: BevToMap,
}

impl GlobalPose {
    /// The record's JSON object, `{"map":..,"bev_to_map":[[..],[..]]}`.
    fn to_json(&self) -> String {
        format!(
            "{{\"map\":{},\"bev_to_map\":{}}}",
            js(&self.map),
            js(&self.bev_to_map.0)
        )
    }
}

impl Sample {
    /// A sample seen by `rig`, with ground truth `scene`.
    pub fn from_rig(
        token: impl Into<String>,
        split: Split,
        rig: &CameraRig,
        left_hand_traffic: bool,
        scene: Scene,
    ) -> Self {
        Sample {
            token: token.into(),
            split,
            camera: rig.intrinsics,
            camera_height: rig.height,
            pitch: rig.pitch,
            roll: rig.roll,
            left_hand_traffic,
            global: None,
            scene,
        }
    }
}

/// One line of `samples.jsonl`.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleRecord {
    /// Identifier (also the scene's token).
    pub token: String,
    /// Its split.
    pub split: Split,
    /// The image, relative to the dataset directory.
    pub image: String,
    /// Intrinsics and size of the image.
    pub camera: Pinhole,
    /// Camera height above the ground (metres).
    pub camera_height: f64,
    /// Camera pitch (radians, positive looks down).
    pub pitch: f64,
    /// Camera roll (radians).
    pub roll: f64,
    /// Whether traffic keeps left.
    pub left_hand_traffic: bool,
    /// Where the BEV frame lies in the source's global frame, when the source knows.
    pub global: Option<GlobalPose>,
    /// The ground truth; `scene.visibility` is the mask's path relative to the dataset
    /// directory.
    pub scene: Scene,
}

impl SampleRecord {
    /// The record as one JSON line (no newline), keys in the documented order.
    pub fn to_json_line(&self) -> String {
        let c = &self.camera;
        format!(
            "{{\"token\":{},\"split\":{},\"image\":{},\"camera\":{{\"fx\":{},\"fy\":{},\"cx\":{},\"cy\":{},\"width\":{},\"height\":{}}},\"camera_height\":{},\"pitch\":{},\"roll\":{},\"left_hand_traffic\":{}{},\"scene\":{}}}",
            js(&self.token),
            js(&self.split),
            js(&self.image),
            js(&c.fx),
            js(&c.fy),
            js(&c.cx),
            js(&c.cy),
            c.width,
            c.height,
            js(&self.camera_height),
            js(&self.pitch),
            js(&self.roll),
            self.left_hand_traffic,
            self.global
                .as_ref()
                .map_or(String::new(), |g| format!(",\"global\":{}", g.to_json())),
            js(&self.scene),
        )
    }
}

/// A value as compact JSON (`null` for what JSON cannot hold, e.g. NaN).
fn js<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".into())
}

fn safe_token(t: &str) -> bool {
    !t.is_empty()
        && !t.starts_with('.')
        && t.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// Whether `p` is a relative path that stays inside the dataset directory.
fn safe_relative(p: &str) -> bool {
    let path = Path::new(p);
    !p.is_empty()
        && path
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// The file extension of encoded image bytes (`png`, `jpg`), by their signature.
fn image_extension(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("png")
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some("jpg")
    } else {
        None
    }
}

/// Encodes a mask as an 8-bit grey PNG, `cols` wide and `rows` high, 255 = set.
pub(crate) fn encode_mask_png(mask: &Mask) -> Result<Vec<u8>, String> {
    let data: Vec<u8> = mask.data().iter().map(|&v| v * 255).collect();
    let img = image::GrayImage::from_raw(mask.cols() as u32, mask.rows() as u32, data)
        .ok_or_else(|| "mask buffer does not match its size".to_owned())?;
    let mut out = io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

/// Decodes a camera image, JPEG or PNG (told apart by their content, not the file name),
/// to 8-bit RGB: the one image path of `prepare`, `train` and `predict`.
///
/// A JPEG must end with its end-of-image marker (`FF D9`, trailing zero bytes allowed):
/// the decoder fills the missing part of a cut file with grey instead of failing.
///
/// # Errors
/// A message saying what the bytes are not: empty, neither JPEG nor PNG, cut short, or
/// the decoder's error.
pub fn decode_image(bytes: &[u8]) -> Result<image::RgbImage, String> {
    Ok(decode_camera_image(bytes)?.to_rgb8())
}

/// [`decode_image`] without the conversion to RGB.
pub fn decode_camera_image(bytes: &[u8]) -> Result<image::DynamicImage, String> {
    if bytes.is_empty() {
        return Err("empty file: expected a JPEG or PNG image".into());
    }
    let format = match image::guess_format(bytes) {
        Ok(f @ (image::ImageFormat::Jpeg | image::ImageFormat::Png)) => f,
        Ok(other) => return Err(format!("expected a JPEG or PNG image, found {other:?}")),
        Err(_) => {
            return Err(format!(
                "expected a JPEG or PNG image, found neither signature (the file starts with {:02x?})",
                &bytes[..bytes.len().min(8)]
            ));
        }
    };
    if format == image::ImageFormat::Jpeg {
        let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
        if !bytes[..end].ends_with(&[0xFF, 0xD9]) {
            return Err(format!(
                "truncated JPEG: its {} bytes end before the end-of-image marker (FF D9)",
                bytes.len()
            ));
        }
    }
    image::load_from_memory_with_format(bytes, format).map_err(|e| e.to_string())
}

/// Reads and decodes a camera image ([`decode_image`]).
///
/// # Errors
/// [`DataError::Read`] for a missing or unreadable file, [`DataError::Image`] naming the
/// file and what is wrong with it.
pub fn read_image(path: &Path) -> Result<image::RgbImage, DataError> {
    let bytes = std::fs::read(path).map_err(|error| DataError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    decode_image(&bytes).map_err(|message| DataError::Image {
        path: path.to_path_buf(),
        message,
    })
}

/// `img` at the network's input size `w x h`: resized bilinearly (`image`'s `Triangle`
/// filter) unless it already has that size. Training and `bevgraph predict` both go
/// through here, so the network sees the same pixels in both.
pub fn input_image(img: &image::RgbImage, w: u32, h: u32) -> std::borrow::Cow<'_, image::RgbImage> {
    if img.dimensions() == (w, h) {
        std::borrow::Cow::Borrowed(img)
    } else {
        std::borrow::Cow::Owned(image::imageops::resize(
            img,
            w,
            h,
            image::imageops::FilterType::Triangle,
        ))
    }
}

/// `img` at `w x h` as OpenCV's `cv2.resize(img.astype(float32), (w, h),
/// interpolation=INTER_LINEAR)` computes it, channel-major (`3 x h x w`), divided by 255:
/// the input of the STSU reference code. Half-pixel centres (`s = (d + 0.5) * scale - 0.5`
/// in `f64`, its fraction rounded to `f32`: the weights OpenCV uses), two taps per axis, no
/// antialiasing, the taps clamped at the borders, rows interpolated horizontally first; no
/// rounding to 8 bits. Measured against OpenCV 5.1 on the nuScenes frame of `testdata/`
/// (1600 x 900 to 800 x 448): within one float step (1.5e-5 of 255). The same size returns
/// the pixels unchanged.
pub fn opencv_bilinear_chw(img: &image::RgbImage, w: u32, h: u32) -> Vec<f32> {
    let (sw, sh) = (img.width() as usize, img.height() as usize);
    let (w, h) = (w as usize, h as usize);
    if (sw, sh) == (w, h) {
        return chw_pixels(img);
    }
    // OpenCV's per-axis taps: index of the first source pixel and its weight pair.
    let taps = |dst: usize, src: usize| -> Vec<(usize, usize, f32, f32)> {
        let scale = src as f64 / dst as f64;
        (0..dst)
            .map(|d| {
                // The position in f64 and its fraction rounded once to f32, as OpenCV
                // computes them (a fraction taken in f32 is off by up to 3e-5 at 900 rows).
                let f = (d as f64 + 0.5) * scale - 0.5;
                let mut s = f.floor() as i64;
                let mut frac = (f - s as f64) as f32;
                if s < 0 {
                    s = 0;
                    frac = 0.0;
                }
                if s >= src as i64 - 1 {
                    s = src as i64 - 1;
                    frac = 0.0;
                }
                let s = s as usize;
                (s, (s + 1).min(src - 1), 1.0 - frac, frac)
            })
            .collect()
    };
    let (xt, yt) = (taps(w, sw), taps(h, sh));
    let raw = img.as_raw();
    let mut out = vec![0.0f32; 3 * w * h];
    let mut rows = [vec![0.0f32; w], vec![0.0f32; w]];
    for c in 0..3 {
        for (y, &(y0, y1, b0, b1)) in yt.iter().enumerate() {
            for (row, sy) in rows.iter_mut().zip([y0, y1]) {
                let line = &raw[sy * sw * 3..(sy + 1) * sw * 3];
                for (v, &(x0, x1, a0, a1)) in row.iter_mut().zip(&xt) {
                    *v = f32::from(line[x0 * 3 + c]) * a0 + f32::from(line[x1 * 3 + c]) * a1;
                }
            }
            let dst = &mut out[(c * h + y) * w..(c * h + y + 1) * w];
            for ((d, r0), r1) in dst.iter_mut().zip(&rows[0]).zip(&rows[1]) {
                *d = (r0 * b0 + r1 * b1) / 255.0;
            }
        }
    }
    out
}

/// An RGB image's pixels as the network reads them: channel-major (`3 x H x W`), in
/// `[0, 1]`.
pub fn chw_pixels(img: &image::RgbImage) -> Vec<f32> {
    let raw = img.as_raw();
    let mut out = Vec::with_capacity(raw.len());
    for c in 0..3 {
        out.extend(raw.iter().skip(c).step_by(3).map(|&v| f32::from(v) / 255.0));
    }
    out
}

/// Decodes a mask PNG (any grey or colour PNG; nonzero = set) of the expected size.
pub fn decode_mask_png(bytes: &[u8], rows: usize, cols: usize) -> Result<Mask, String> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| e.to_string())?
        .into_luma8();
    if img.width() as usize != cols || img.height() as usize != rows {
        return Err(format!(
            "expected a {cols} x {rows} mask, found {} x {}",
            img.width(),
            img.height()
        ));
    }
    let data: Vec<u8> = img
        .into_raw()
        .into_iter()
        .map(|v| u8::from(v > 0))
        .collect();
    Mask::from_vec(rows, cols, data).map_err(|e| e.to_string())
}

/// Writes a dataset directory: [`DatasetWriter::create`], [`DatasetWriter::add`] per
/// sample, [`DatasetWriter::finish`].
///
/// Images and masks are written (atomically) as samples are added; `samples.jsonl` and
/// then `dataset.json` are written (atomically) by `finish`, so a directory with a
/// `dataset.json` holds a complete dataset.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    meta: DatasetMeta,
    classes: ClassList,
    records: Vec<SampleRecord>,
    tokens: BTreeMap<String, usize>,
}

impl DatasetWriter {
    /// Starts a dataset in `dir` (created if missing, with `images/` and `masks/`).
    ///
    /// # Errors
    /// [`DataError::Exists`] if `dir` already holds a `dataset.json` or `samples.jsonl`;
    /// [`DataError::Invalid`] (naming `dataset.json`) for invalid metadata;
    /// [`DataError::Write`] if the directories cannot be created.
    pub fn create(dir: &Path, meta: DatasetMeta) -> Result<Self, DataError> {
        for what in [META_FILE, SAMPLES_FILE] {
            if dir.join(what).exists() {
                return Err(DataError::Exists {
                    dir: dir.to_path_buf(),
                    what,
                });
            }
        }
        let classes = meta.check(&dir.join(META_FILE))?;
        for sub in ["images", "masks"] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|error| DataError::Write { path: p, error })?;
        }
        Ok(DatasetWriter {
            dir: dir.to_path_buf(),
            meta,
            classes,
            records: Vec::new(),
            tokens: BTreeMap::new(),
        })
    }

    /// The metadata being written.
    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }

    /// Adds a sample: writes `image` (encoded JPEG or PNG bytes) to `images/TOKEN.jpg|png`
    /// and `mask` (on the dataset's grid) to `masks/TOKEN.png`, and records the sample.
    /// The scene's token is set to the sample's and its visibility to the mask's path.
    ///
    /// # Errors
    /// [`DataError::BadSample`] for a bad or repeated token, a scene that is not valid
    /// ground truth for the dataset's classes, image bytes that are neither PNG nor JPEG, a
    /// mask of the wrong size, or a bad camera; [`DataError::Scene`] / [`DataError::Image`]
    /// if a file cannot be written.
    pub fn add(
        &mut self,
        sample: Sample,
        image: &[u8],
        mask: Option<&Mask>,
    ) -> Result<&SampleRecord, DataError> {
        if let Some(first) = self.tokens.get(&sample.token) {
            return Err(DataError::BadSample {
                token: sample.token.clone(),
                message: format!("duplicate token (first was sample {first})"),
            });
        }
        let token = sample.token.clone();
        let record = store_sample(&self.dir, &self.meta, &self.classes, sample, image, mask)?;
        self.tokens.insert(record.token.clone(), self.records.len());
        self.records.push(record);
        self.records.last().ok_or_else(|| DataError::BadSample {
            token,
            message: "internal: record lost".into(),
        })
    }

    /// Writes `samples.jsonl` and then `dataset.json` (with the counts per split), each
    /// atomically, and returns the metadata written.
    ///
    /// # Errors
    /// [`DataError::Scene`] (a write error naming the file).
    pub fn finish(mut self) -> Result<DatasetMeta, DataError> {
        write_index(&self.dir, &mut self.meta, &self.records)?;
        Ok(self.meta)
    }
}

/// The one way a sample's files are stored (shared by [`DatasetWriter::add`] and the
/// parallel `prepare` driver): checks the sample against `meta` and `classes`, writes
/// `image` to `images/TOKEN.jpg|png` and `mask` to `masks/TOKEN.png` (atomically) and
/// returns its record. Does not check that the token is new.
pub fn store_sample(
    dir: &Path,
    meta: &DatasetMeta,
    classes: &ClassList,
    sample: Sample,
    image: &[u8],
    mask: Option<&Mask>,
) -> Result<SampleRecord, DataError> {
    let token = sample.token.clone();
    let bad = |message: String| DataError::BadSample {
        token: token.clone(),
        message,
    };
    if !safe_token(&sample.token) {
        return Err(bad(
            "tokens are non-empty and use letters, digits, '-', '_' and '.' only (not first)"
                .into(),
        ));
    }
    check_camera(&sample).map_err(|(field, m)| bad(format!("{field}: {m}")))?;
    let Some(ext) = image_extension(image) else {
        return Err(bad("the image bytes are neither PNG nor JPEG".into()));
    };
    if let Some(m) = mask
        && (m.rows() != meta.grid.rows || m.cols() != meta.grid.cols)
    {
        return Err(bad(format!(
            "mask is {} x {} cells, the dataset's grid is {} x {}",
            m.rows(),
            m.cols(),
            meta.grid.rows,
            meta.grid.cols
        )));
    }
    let mut scene = sample.scene;
    scene.token = sample.token.clone();
    let image_rel = format!("images/{}.{ext}", sample.token);
    let mask_rel = mask.map(|_| format!("masks/{}.png", sample.token));
    scene.visibility = mask_rel.clone();
    scene::validate(&scene, &ReadOptions::ground_truth(classes))
        .map_err(|v| bad(format!("scene: {v}")))?;
    if let Some(m) = mask {
        let path = dir.join(mask_rel.as_deref().unwrap_or_default());
        let png = encode_mask_png(m).map_err(|message| DataError::Image {
            path: path.clone(),
            message,
        })?;
        scene::write_bytes_atomic(&path, &png)?;
    }
    scene::write_bytes_atomic(&dir.join(&image_rel), image)?;
    Ok(SampleRecord {
        token: sample.token,
        split: sample.split,
        image: image_rel,
        camera: sample.camera,
        camera_height: sample.camera_height,
        pitch: sample.pitch,
        roll: sample.roll,
        left_hand_traffic: sample.left_hand_traffic,
        global: sample.global,
        scene,
    })
}

/// Samples per split of `records`.
pub fn count_splits(records: &[SampleRecord]) -> Counts {
    let mut counts = Counts::default();
    for r in records {
        match r.split {
            Split::Train => counts.train += 1,
            Split::Val => counts.val += 1,
            Split::Unassigned => counts.unassigned += 1,
        }
    }
    counts
}

/// Writes `samples.jsonl` (the records in order) and then `dataset.json` (with the counts
/// per split set in `meta`), each atomically: the end of every dataset writer.
pub fn write_index(
    dir: &Path,
    meta: &mut DatasetMeta,
    records: &[SampleRecord],
) -> Result<(), DataError> {
    meta.counts = count_splits(records);
    scene::write_atomic(&dir.join(SAMPLES_FILE), |w| {
        for r in records {
            w.write_all(r.to_json_line().as_bytes())?;
            w.write_all(b"\n")?;
        }
        Ok(())
    })?;
    let meta = &*meta;
    scene::write_atomic(&dir.join(META_FILE), |w| {
        serde_json::to_writer_pretty(&mut *w, meta).map_err(io::Error::other)?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

fn check_camera(s: &Sample) -> Result<(), (&'static str, String)> {
    let c = &s.camera;
    for (name, v, positive) in [
        ("camera.fx", c.fx, true),
        ("camera.fy", c.fy, true),
        ("camera.cx", c.cx, false),
        ("camera.cy", c.cy, false),
        ("camera_height", s.camera_height, true),
        ("pitch", s.pitch, false),
        ("roll", s.roll, false),
    ] {
        if !v.is_finite() || (positive && v <= 0.0) {
            let what = if positive {
                "a positive number"
            } else {
                "a finite number"
            };
            return Err((name, format!("expected {what}, found {v}")));
        }
    }
    if c.width == 0 || c.height == 0 {
        return Err((
            "camera",
            format!(
                "expected a positive image size, found {} x {}",
                c.width, c.height
            ),
        ));
    }
    Ok(())
}

/// An opened, validated dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// The dataset directory.
    pub dir: PathBuf,
    /// `dataset.json`.
    pub meta: DatasetMeta,
    /// The class list of `meta`.
    pub classes: ClassList,
    /// Every sample, in file order.
    pub samples: Vec<SampleRecord>,
}

/// Where a value in `samples.jsonl` is, for messages.
struct Ctx<'a> {
    path: &'a Path,
    line: usize,
}

impl Ctx<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> DataError {
        DataError::Invalid {
            path: self.path.to_path_buf(),
            line: Some(self.line),
            column: None,
            field: field.into(),
            message: message.into(),
        }
    }
}

/// A short description of a JSON value, for "found ..." in messages.
fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("{b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) if s.len() > 40 => format!("a string ({} characters)", s.len()),
        Value::String(s) => format!("the string {s:?}"),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "an object".into(),
    }
}

/// A leaf of a `samples.jsonl` record, read as a JSON value and checked by `check`, whose
/// message ("expected a positive number, found the string \"x\"") becomes the error at the
/// leaf's field path.
fn checked_leaf<'de, D, T>(
    d: D,
    check: impl FnOnce(&Value) -> Option<T>,
    what: &str,
) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let v = Value::deserialize(d)?;
    check(&v)
        .ok_or_else(|| serde::de::Error::custom(format!("expected {what}, found {}", describe(&v))))
}

/// A number greater than zero.
fn positive<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    checked_leaf(
        d,
        |v| v.as_f64().filter(|x| x.is_finite() && *x > 0.0),
        "a positive number",
    )
}

/// A finite number.
fn finite<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    checked_leaf(
        d,
        |v| v.as_f64().filter(|x| x.is_finite()),
        "a finite number",
    )
}

/// An image side in pixels.
fn pixels<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    checked_leaf(
        d,
        |v| {
            v.as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .filter(|&n| n > 0)
        },
        "a positive whole number of pixels",
    )
}

/// A split name.
fn split<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Split, D::Error> {
    checked_leaf(
        d,
        |v| v.as_str().and_then(Split::parse),
        "\"train\", \"val\" or \"unassigned\"",
    )
}

/// True or false.
fn boolean<'de, D: serde::Deserializer<'de>>(d: D) -> Result<bool, D::Error> {
    checked_leaf(d, Value::as_bool, "true or false")
}

/// The camera of a `samples.jsonl` line as written.
#[derive(Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a camera object (fx, fy, cx, cy, width, height)"
)]
struct RawCamera {
    #[serde(deserialize_with = "positive")]
    fx: f64,
    #[serde(deserialize_with = "positive")]
    fy: f64,
    #[serde(deserialize_with = "finite")]
    cx: f64,
    #[serde(deserialize_with = "finite")]
    cy: f64,
    #[serde(deserialize_with = "pixels")]
    width: u32,
    #[serde(deserialize_with = "pixels")]
    height: u32,
}

/// The `global` object of a `samples.jsonl` line.
#[derive(Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a global pose object (map, bev_to_map)"
)]
struct RawGlobal {
    map: String,
    bev_to_map: [[f64; 3]; 2],
}

/// A `samples.jsonl` line as written: its types and ranges checked by serde (the errors
/// with their field path), its token, files and scene by [`parse_record`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields, expecting = "a sample record (a JSON object)")]
struct RawRecord {
    token: String,
    #[serde(deserialize_with = "split")]
    split: Split,
    image: String,
    camera: RawCamera,
    #[serde(deserialize_with = "positive")]
    camera_height: f64,
    #[serde(deserialize_with = "finite")]
    pitch: f64,
    #[serde(deserialize_with = "finite")]
    roll: f64,
    #[serde(deserialize_with = "boolean")]
    left_hand_traffic: bool,
    #[serde(default)]
    global: Option<RawGlobal>,
    /// Read as a value, so that a syntax error in it has its path; parsed as a ground-truth
    /// scene by `scene::parse_scene`.
    scene: Value,
}

fn parse_record(
    text: &str,
    ctx: &Ctx<'_>,
    dir: &Path,
    classes: &ClassList,
) -> Result<SampleRecord, DataError> {
    let raw: RawRecord = scene::json::from_str(text).map_err(|e| DataError::Invalid {
        path: ctx.path.to_path_buf(),
        line: Some(ctx.line),
        column: Some(e.column),
        message: if e.syntax {
            format!("invalid JSON: {}", e.message)
        } else {
            e.message
        },
        field: e.field,
    })?;
    if !safe_token(&raw.token) {
        return Err(ctx.err(
            "token",
            format!(
                "expected a token of letters, digits, '-', '_', '.', found {:?}",
                raw.token
            ),
        ));
    }
    check_file(&raw.image, "image", dir, ctx)?;
    if !raw.scene.is_object() {
        return Err(ctx.err(
            "scene",
            format!("expected a scene object, found {}", describe(&raw.scene)),
        ));
    }
    let scene_text = raw.scene.to_string();
    let source = Source::new(ctx.path, ctx.line);
    let (scene, _warnings) =
        scene::parse_scene(&scene_text, &source, &ReadOptions::ground_truth(classes)).map_err(
            |e| match e {
                SceneError::Invalid { field, message, .. } => {
                    let field = if field.is_empty() {
                        "scene".to_owned()
                    } else {
                        format!("scene.{field}")
                    };
                    ctx.err(field, message)
                }
                other => ctx.err("scene", other.to_string()),
            },
        )?;
    if scene.token != raw.token {
        return Err(ctx.err(
            "scene.token",
            format!(
                "expected the record's token {:?}, found {:?}",
                raw.token, scene.token
            ),
        ));
    }
    if let Some(v) = &scene.visibility {
        check_file(v, "scene.visibility", dir, ctx)?;
    }
    let global = match raw.global {
        None => None,
        Some(g) => {
            let bev_to_map = BevToMap(g.bev_to_map);
            if !bev_to_map.is_valid() {
                return Err(ctx.err(
                    "global.bev_to_map",
                    "expected an affine map of the plane (finite, its 2 x 2 part invertible)",
                ));
            }
            Some(GlobalPose {
                map: g.map,
                bev_to_map,
            })
        }
    };
    let cam = raw.camera;
    Ok(SampleRecord {
        token: raw.token,
        split: raw.split,
        image: raw.image,
        camera: Pinhole {
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            width: cam.width,
            height: cam.height,
        },
        camera_height: raw.camera_height,
        pitch: raw.pitch,
        roll: raw.roll,
        left_hand_traffic: raw.left_hand_traffic,
        global,
        scene,
    })
}

/// Parses and validates one `samples.jsonl`-format line (`line` is 1-based, for messages;
/// files are looked up in `dir`).
pub fn parse_record_line(
    text: &str,
    path: &Path,
    line: usize,
    dir: &Path,
    classes: &ClassList,
) -> Result<SampleRecord, DataError> {
    parse_record(text, &Ctx { path, line }, dir, classes)
}

fn check_file(rel: &str, field: &str, dir: &Path, ctx: &Ctx<'_>) -> Result<(), DataError> {
    if !safe_relative(rel) {
        return Err(ctx.err(
            field,
            format!("expected a path relative to the dataset directory (no '..'), found {rel:?}"),
        ));
    }
    if !dir.join(rel).is_file() {
        return Err(ctx.err(
            field,
            format!("file {rel:?} does not exist in {}", dir.display()),
        ));
    }
    Ok(())
}

impl Dataset {
    /// Opens and validates the dataset in `dir`: `dataset.json` (format version, ROI,
    /// grid, classes, Bezier metadata), every line of `samples.jsonl` (fields, types,
    /// the scene as ground truth for the dataset's classes, token uniqueness, the image
    /// and mask files exist) and the counts per split.
    ///
    /// # Errors
    /// [`DataError::Read`] for a missing or unreadable file; [`DataError::Invalid`] naming
    /// the file, the line and the field of the first problem.
    pub fn open(dir: &Path) -> Result<Dataset, DataError> {
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).map_err(|error| DataError::Read {
            path: meta_path.clone(),
            error,
        })?;
        let meta: DatasetMeta = scene::json::from_str(&text).map_err(|e| DataError::Invalid {
            path: meta_path.clone(),
            line: Some(e.line),
            column: Some(e.column),
            field: e.field,
            message: e.message,
        })?;
        let classes = meta.check(&meta_path)?;

        let samples_path = dir.join(SAMPLES_FILE);
        let text = std::fs::read_to_string(&samples_path).map_err(|error| DataError::Read {
            path: samples_path.clone(),
            error,
        })?;
        let mut samples = Vec::new();
        let mut tokens: BTreeMap<String, usize> = BTreeMap::new();
        for (k, raw) in text.split('\n').enumerate() {
            let line = raw.strip_suffix('\r').unwrap_or(raw);
            if line.trim().is_empty() {
                continue;
            }
            let ctx = Ctx {
                path: &samples_path,
                line: k + 1,
            };
            let record = parse_record(line, &ctx, dir, &classes)?;
            if let Some(first) = tokens.insert(record.token.clone(), k + 1) {
                return Err(ctx.err(
                    "token",
                    format!("duplicate token {:?} (first on line {first})", record.token),
                ));
            }
            samples.push(record);
        }
        let counts = count_splits(&samples);
        if counts != meta.counts {
            return Err(DataError::Invalid {
                path: meta_path,
                line: None,
                column: None,
                field: "counts".into(),
                message: format!(
                    "{} says train {}, val {}, unassigned {}; {} holds train {}, val {}, unassigned {}",
                    META_FILE,
                    meta.counts.train,
                    meta.counts.val,
                    meta.counts.unassigned,
                    SAMPLES_FILE,
                    counts.train,
                    counts.val,
                    counts.unassigned
                ),
            });
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            meta,
            classes,
            samples,
        })
    }

    /// The ROI of the dataset.
    pub fn roi(&self) -> Roi {
        self.meta.roi()
    }

    /// The path of a sample's image.
    pub fn image_path(&self, record: &SampleRecord) -> PathBuf {
        self.dir.join(&record.image)
    }

    /// The path of a sample's visibility mask, if it has one.
    pub(crate) fn mask_path(&self, record: &SampleRecord) -> Option<PathBuf> {
        record.scene.visibility.as_ref().map(|v| self.dir.join(v))
    }

    /// Reads a sample's visibility mask (`None` if it has none).
    ///
    /// # Errors
    /// [`DataError::Read`] or [`DataError::Image`] (not a PNG of the grid's size).
    pub fn load_mask(&self, record: &SampleRecord) -> Result<Option<Mask>, DataError> {
        let Some(path) = self.mask_path(record) else {
            return Ok(None);
        };
        let bytes = std::fs::read(&path).map_err(|error| DataError::Read {
            path: path.clone(),
            error,
        })?;
        decode_mask_png(&bytes, self.meta.grid.rows, self.meta.grid.cols)
            .map(Some)
            .map_err(|message| DataError::Image { path, message })
    }

    /// The ground-truth scenes of one split (`train`, `val`, `unassigned`, or `all`) with
    /// their visibility masks, in file order: what `bevgraph eval --gt DIR --split S`
    /// scores.
    ///
    /// # Errors
    /// [`DataError::Invalid`] for a split without samples (the message gives the counts);
    /// a mask that cannot be read.
    pub fn split_ground_truth(
        &self,
        split: &str,
    ) -> Result<(Vec<Scene>, Vec<Option<Mask>>), DataError> {
        let records: Vec<&SampleRecord> = self
            .samples
            .iter()
            .filter(|r| split == "all" || r.split.name() == split)
            .collect();
        if records.is_empty() {
            let c = &self.meta.counts;
            return Err(DataError::Invalid {
                path: self.dir.clone(),
                line: None,
                column: None,
                field: String::new(),
                message: format!(
                    "no samples in split {split:?} (the dataset has {} train, {} val, {} unassigned); use --split all|train|val|unassigned",
                    c.train, c.val, c.unassigned
                ),
            });
        }
        let masks = records
            .iter()
            .map(|r| self.load_mask(r))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((
            records.into_iter().map(|r| r.scene.clone()).collect(),
            masks,
        ))
    }
}

/// The visibility masks of scenes read from the scene file `gt_path`: one per scene when
/// any names a visibility PNG (relative to the file's directory, on the default grid),
/// else none (every cell visible).
///
/// # Errors
/// [`DataError::Image`] naming the mask that cannot be read or decoded.
pub fn visibility_masks(gt_path: &Path, gt: &[Scene]) -> Result<Vec<Option<Mask>>, DataError> {
    if gt.iter().all(|s| s.visibility.is_none()) {
        return Ok(Vec::new());
    }
    let roi = Roi::default();
    let base = gt_path.parent().unwrap_or(Path::new("."));
    gt.iter()
        .map(|s| match &s.visibility {
            None => Ok(None),
            Some(rel) => {
                let path = base.join(rel);
                let bytes = std::fs::read(&path).map_err(|error| DataError::Image {
                    path: path.clone(),
                    message: format!("cannot read the visibility mask: {error}"),
                })?;
                decode_mask_png(&bytes, roi.rows(), roi.cols())
                    .map(Some)
                    .map_err(|message| DataError::Image {
                        path,
                        message: format!("visibility mask: {message}"),
                    })
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::groundtruth::ground_truth;
    use synth::worldgen::{GENERATOR_VERSION, WorldConfig, generate_world, sample_rng};

    fn png(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_pixel(w, h, image::Rgb([10, 200, 30]));
        let mut out = io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .expect("encode");
        out.into_inner()
    }

    fn jpeg(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_pixel(w, h, image::Rgb([10, 200, 30]));
        let mut out = io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Jpeg)
            .expect("encode");
        out.into_inner()
    }

    fn meta(cfg: &WorldConfig) -> DatasetMeta {
        let mut m = DatasetMeta::new(
            "test",
            "synthetic",
            &Roi::default(),
            &ClassList::paper(),
            Parametrisation::ChordLength,
        );
        m.generator = Some(GeneratorMeta {
            name: "bevgraph-worldgen".into(),
            version: GENERATOR_VERSION,
            config: serde_json::to_value(cfg).expect("config"),
        });
        m.seed = Some(7);
        m
    }

    /// Writes a dataset of three generated samples; returns the records and masks.
    fn write_three(dir: &Path) -> (DatasetMeta, Vec<SampleRecord>, Vec<Mask>) {
        let cfg = WorldConfig::default();
        let mut writer = DatasetWriter::create(dir, meta(&cfg)).expect("create");
        let (mut records, mut masks) = (Vec::new(), Vec::new());
        for i in 0..3u64 {
            let (w, rig) = generate_world(&mut sample_rng(7, i), &cfg);
            let g = ground_truth(
                &w,
                &rig,
                &Roi::default(),
                &ClassList::paper(),
                Parametrisation::ChordLength,
            );
            let split = if i == 1 { Split::Val } else { Split::Train };
            let mut sample = Sample::from_rig(
                format!("s-{i:03}"),
                split,
                &rig,
                w.left_hand_traffic,
                g.scene,
            );
            // The first sample has a global pose (a real source's), the others none.
            if i == 0 {
                sample.global = Some(GlobalPose {
                    map: "boston-seaport".into(),
                    bev_to_map: BevToMap([[0.0, -1.0, 100.5], [1.0, 0.0, -20.25]]),
                });
            }
            let image = if i == 2 { jpeg(16, 8) } else { png(16, 8) };
            records.push(
                writer
                    .add(sample, &image, Some(&g.visibility))
                    .expect("add")
                    .clone(),
            );
            masks.push(g.visibility);
        }
        let meta = writer.finish().expect("finish");
        (meta, records, masks)
    }

    fn open_err(dir: &Path) -> String {
        match Dataset::open(dir) {
            Ok(_) => "no error".into(),
            Err(e) => e.to_string(),
        }
    }

    fn edit_line(dir: &Path, line: usize, mut f: impl FnMut(&str) -> String) {
        let path = dir.join(SAMPLES_FILE);
        let text = std::fs::read_to_string(&path).expect("read");
        let out: Vec<String> = text
            .lines()
            .enumerate()
            .map(|(k, l)| if k + 1 == line { f(l) } else { l.to_owned() })
            .collect();
        std::fs::write(&path, out.join("\n") + "\n").expect("write");
    }

    #[test]
    fn splits_are_exact_and_spread() {
        let val = (0..1000)
            .filter(|&i| split_for(i, 0.1) == Split::Val)
            .count();
        assert_eq!(val, 100);
        assert_eq!(split_for(0, 0.0), Split::Train);
        assert!((0..10).all(|i| split_for(i, 1.0) == Split::Val));
    }

    #[test]
    fn three_samples_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (meta, records, masks) = write_three(dir.path());
        assert_eq!(
            meta.counts,
            Counts {
                train: 2,
                val: 1,
                unassigned: 0
            }
        );
        let ds = Dataset::open(dir.path()).expect("open");
        assert_eq!(ds.meta, meta);
        assert_eq!(ds.samples, records);
        assert_eq!(ds.classes, ClassList::paper());
        assert_eq!(ds.roi(), Roi::default());
        for (r, m) in ds.samples.iter().zip(&masks) {
            assert_eq!(ds.load_mask(r).expect("mask").as_ref(), Some(m));
            assert!(ds.image_path(r).is_file());
            assert_eq!(r.scene.token, r.token);
        }
        assert_eq!(ds.samples[2].image, "images/s-002.jpg");
        assert_eq!(
            ds.samples[0].scene.visibility.as_deref(),
            Some("masks/s-000.png")
        );
        // The documented layout.
        let text = std::fs::read_to_string(dir.path().join(SAMPLES_FILE)).expect("read");
        assert!(text.starts_with(
            r#"{"token":"s-000","split":"train","image":"images/s-000.png","camera":{"fx":"#
        ));
        assert!(text.lines().all(|l| l.contains(r#","scene":{"token":"#)));
        let meta_text = std::fs::read_to_string(dir.path().join(META_FILE)).expect("read");
        assert!(
            meta_text.contains(r#""parametrisation": "chord_length""#),
            "{meta_text}"
        );
        // A mask PNG is 200 wide, 196 high, 8-bit grey.
        let png = image::open(dir.path().join("masks/s-000.png")).expect("png");
        assert_eq!((png.width(), png.height()), (200, 196));
        assert_eq!(png.color(), image::ColorType::L8);
        // The writer refuses to overwrite.
        let again = DatasetWriter::create(dir.path(), meta.clone()).map(|_| ());
        assert!(matches!(again, Err(DataError::Exists { .. })));
    }

    #[test]
    fn a_corrupt_line_names_the_line_and_the_field() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        write_three(d);
        let samples = d.join(SAMPLES_FILE);
        let name = samples.display().to_string();

        let mut column = 0;
        edit_line(d, 2, |l| {
            let at = l.find(r#""fx":"#).expect("fx") + 5;
            let end = at + l[at..].find(',').expect("comma");
            // serde stops at the value's last character.
            column = at + r#""abc""#.len();
            format!("{}\"abc\"{}", &l[..at], &l[end..])
        });
        assert_eq!(
            open_err(d),
            format!(
                r#"{name}:2:{column}: camera.fx: expected a positive number, found the string "abc""#
            )
        );

        write_fresh(d);
        edit_line(d, 3, |l| l.replacen(r#""edges":"#, r#""edgez":"#, 1));
        let e = open_err(d);
        assert!(e.starts_with(&format!("{name}:3: scene.edgez: ")), "{e}");

        write_fresh(d);
        edit_line(d, 1, |l| {
            l.replacen(r#""split":"train""#, r#""split":"test""#, 1)
        });
        let e = open_err(d);
        assert!(
            e.starts_with(&format!("{name}:1:"))
                && e.contains(
                    r#": split: expected "train", "val" or "unassigned", found the string "test""#
                ),
            "{e}"
        );

        write_fresh(d);
        edit_line(d, 1, |l| {
            l.replacen(
                r#""bev_to_map":[[0.0,-1.0,100.5],[1.0,0.0,-20.25]]"#,
                r#""bev_to_map":[[1.0,2.0,0.0],[2.0,4.0,0.0]]"#,
                1,
            )
        });
        assert_eq!(
            open_err(d),
            format!(
                "{name}:1: global.bev_to_map: expected an affine map of the plane (finite, its 2 x 2 part invertible)"
            )
        );

        write_fresh(d);
        edit_line(d, 2, |l| l[..l.len() / 2].to_owned());
        let e = open_err(d);
        assert!(
            e.starts_with(&format!("{name}:2:")) && e.contains("invalid JSON"),
            "{e}"
        );

        write_fresh(d);
        edit_line(d, 1, |l| {
            l.replacen(
                r#""left_hand_traffic":"#,
                r#""lht":true,"left_hand_traffic":"#,
                1,
            )
        });
        let e = open_err(d);
        assert!(
            e.starts_with(&format!("{name}:1:"))
                && e.contains(": lht: unknown field `lht`, expected one of `token`, `split`"),
            "{e}"
        );

        write_fresh(d);
        std::fs::remove_file(d.join("images/s-001.png")).expect("rm");
        let e = open_err(d);
        assert!(
            e.starts_with(&format!(
                r#"{name}:2: image: file "images/s-001.png" does not exist"#
            )),
            "{e}"
        );

        write_fresh(d);
        let first = std::fs::read_to_string(&samples).expect("read");
        let line1 = first.lines().next().expect("line").to_owned();
        std::fs::write(&samples, format!("{first}{line1}\n")).expect("write");
        let e = open_err(d);
        assert!(
            e.starts_with(&format!(
                r#"{name}:4: token: duplicate token "s-000" (first on line 1)"#
            )),
            "{e}"
        );

        write_fresh(d);
        let text = std::fs::read_to_string(&samples).expect("read");
        let two: Vec<&str> = text.lines().take(2).collect();
        std::fs::write(&samples, two.join("\n") + "\n").expect("write");
        let e = open_err(d);
        assert!(e.contains("dataset.json: counts: "), "{e}");

        write_fresh(d);
        let meta_path = d.join(META_FILE);
        let m = std::fs::read_to_string(&meta_path).expect("read");
        std::fs::write(
            &meta_path,
            m.replacen(r#""format_version": 1"#, r#""format_version": 9"#, 1),
        )
        .expect("write");
        let e = open_err(d);
        assert!(e.ends_with("dataset.json: format_version: unsupported format version 9 (this program reads version 1)"), "{e}");
    }

    /// Rewrites the three-sample dataset in `d` from scratch.
    fn write_fresh(d: &Path) {
        for f in [META_FILE, SAMPLES_FILE] {
            let _ = std::fs::remove_file(d.join(f));
        }
        write_three(d);
    }

    #[test]
    fn the_writer_refuses_bad_samples() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = WorldConfig::default();
        let mut w = DatasetWriter::create(dir.path(), meta(&cfg)).expect("create");
        let rig = generate_world(&mut sample_rng(1, 1), &cfg).1;
        let sample =
            |token: &str, scene: Scene| Sample::from_rig(token, Split::Train, &rig, false, scene);
        let img = png(4, 4);
        let bad = |r: Result<&SampleRecord, DataError>| r.map(|_| ()).map_err(|e| e.to_string());
        assert!(
            bad(w.add(sample("a/b", Scene::new("x")), &img, None))
                .is_err_and(|e| e.contains("tokens are"))
        );
        assert!(
            bad(w.add(sample("a", Scene::new("x")), b"GIF89a", None))
                .is_err_and(|e| e.contains("neither PNG nor JPEG"))
        );
        let mut scene = Scene::new("x");
        scene.objects.push(scene::Object {
            class: "tram".into(),
            center: [0.0, 10.0],
            length: 10.0,
            width: 2.5,
            yaw: 0.0,
            score: None,
        });
        assert!(
            bad(w.add(sample("a", scene), &img, None))
                .is_err_and(|e| e.contains("objects[0].class: unknown class"))
        );
        let small = Mask::new(10, 10);
        assert!(
            bad(w.add(sample("a", Scene::new("a")), &img, Some(&small)))
                .is_err_and(|e| e.contains("mask is 10 x 10"))
        );
        assert!(
            w.add(sample("a", Scene::new("ignored")), &img, None)
                .is_ok()
        );
        assert!(
            bad(w.add(sample("a", Scene::new("a")), &img, None))
                .is_err_and(|e| e.contains("duplicate token"))
        );
        let meta = w.finish().expect("finish");
        assert_eq!(meta.counts.train, 1);
        let ds = Dataset::open(dir.path()).expect("open");
        assert_eq!(ds.samples[0].scene.token, "a");
        assert_eq!(ds.samples[0].scene.visibility, None);
    }

    #[test]
    fn bad_metadata_is_refused_by_the_writer() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut m = meta(&WorldConfig::default());
        m.resolution = 0.3;
        let e = DatasetWriter::create(dir.path(), m)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(e.is_err_and(|e| e.contains("dataset.json: roi: invalid region of interest")));
        let mut m = meta(&WorldConfig::default());
        m.classes.push("car".into());
        let e = DatasetWriter::create(dir.path(), m)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            e.is_err_and(|e| e.contains("dataset.json: classes: class 6: duplicate class name"))
        );
    }
}
