//! The refined semantic map of a prediction (the refinement net's output, docs/model.md §1):
//! per-class probabilities on the BEV label grid, stored as a PNG beside the scene file and
//! referenced from the scene.
//!
//! # Format (version 1)
//!
//! - The scene field (predictions only):
//!   `"semantic": {"path": "pred.semantic/TOKEN.png", "classes": ["car", "truck", ...]}`.
//!   `path` is relative to the directory of the scene file (or absolute); `classes` names
//!   the map's planes in order, each a class of the file's class list, no repetitions.
//! - The PNG: 16-bit grayscale, [`GRID`]`[1]` = 200 pixels wide and `C` x [`GRID`]`[0]` =
//!   `C` x 196 pixels high: the `C` class planes stacked vertically in the order of
//!   `classes`, each the 196 x 200 grid of docs/protocol.md §1 (row 0 the far edge, column 0 the
//!   left edge). A pixel is `round(p * 65535)` for the class probability `p`. The background
//!   (no-object) class is not stored: it is `1 -` the sum of the planes.
//!
//! The scene reader checks the field and the PNG's header (the file exists, is a 16-bit
//! grey PNG of the size the class count gives); [`SemanticMap::read`] decodes it.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageBuffer, ImageDecoder, ImageFormat, ImageReader, Luma};

use crate::error::SceneError;

/// The grid of every semantic map, `[rows, cols]`: the 196 x 200 label grid of docs/protocol.md §1.
pub const GRID: [usize; 2] = [196, 200];

/// The largest stored value: probability 1.
const FULL: f64 = 65535.0;

/// A scene's reference to its semantic map file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SemanticRef {
    /// The PNG's path, relative to the directory of the scene file (or absolute).
    pub path: String,
    /// The class of each plane, in order.
    pub classes: Vec<String>,
}

impl SemanticRef {
    /// The PNG's path resolved against the scene file it came from (or will be written to):
    /// a relative path is taken relative to the directory of `scenes_file`.
    pub fn resolve(&self, scenes_file: &Path) -> PathBuf {
        let p = Path::new(&self.path);
        if p.is_absolute() {
            return p.to_path_buf();
        }
        scenes_file.parent().unwrap_or(Path::new("")).join(p)
    }
}

/// Why a semantic map could not be made, read or written.
#[derive(Debug, thiserror::Error)]
pub enum SemanticError {
    /// Probabilities that do not fit the classes and the grid, or are not finite.
    #[error("semantic map: {0}")]
    Invalid(String),
    /// The PNG could not be read, decoded or encoded, or does not fit.
    #[error("{}: {message}", path.display())]
    File {
        /// The PNG.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Writing the file.
    #[error(transparent)]
    Write(#[from] SceneError),
}

/// Per-class probabilities on [`GRID`], quantised to 16 bits as stored.
#[derive(Clone, Debug, PartialEq)]
pub struct SemanticMap {
    classes: Vec<String>,
    /// `C` planes of `rows * cols` values, row-major.
    values: Vec<u16>,
}

impl SemanticMap {
    /// A map from probabilities `[C, rows, cols]` (row-major, `C = classes.len()`, the grid
    /// [`GRID`]); values are clipped to `[0, 1]` and stored as `round(p * 65535)`.
    ///
    /// # Errors
    /// [`SemanticError::Invalid`] for a wrong length, no class, or a non-finite value.
    pub fn from_probabilities(classes: Vec<String>, probs: &[f32]) -> Result<Self, SemanticError> {
        let plane = GRID[0] * GRID[1];
        if classes.is_empty() {
            return Err(SemanticError::Invalid("no class planes".into()));
        }
        if probs.len() != classes.len() * plane {
            return Err(SemanticError::Invalid(format!(
                "{} values for {} classes of {} x {} cells (expected {})",
                probs.len(),
                classes.len(),
                GRID[0],
                GRID[1],
                classes.len() * plane
            )));
        }
        if let Some(i) = probs.iter().position(|p| !p.is_finite()) {
            return Err(SemanticError::Invalid(format!(
                "class {:?}, cell {}: probability {} is not finite",
                classes[i / plane],
                i % plane,
                probs[i]
            )));
        }
        let values = probs
            .iter()
            .map(|&p| (f64::from(p).clamp(0.0, 1.0) * FULL).round() as u16)
            .collect();
        Ok(SemanticMap { classes, values })
    }

    /// The class of each plane.
    pub fn classes(&self) -> &[String] {
        &self.classes
    }

    /// The stored values of plane `k` (row-major, [`GRID`]); `None` past the last plane.
    pub fn plane(&self, k: usize) -> Option<&[u16]> {
        let n = GRID[0] * GRID[1];
        self.values.get(k * n..(k + 1) * n)
    }

    /// The probability a stored value stands for.
    pub fn probability(value: u16) -> f64 {
        f64::from(value) / FULL
    }

    /// The PNG bytes (the format of the [module docs](self)).
    ///
    /// # Errors
    /// [`SemanticError::File`] (naming `path`, where it will be written) if encoding fails.
    pub fn encode_png(&self, path: &Path) -> Result<Vec<u8>, SemanticError> {
        let [rows, cols] = GRID;
        let height = rows * self.classes.len();
        let img: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(cols as u32, height as u32, self.values.clone()).ok_or_else(
                || {
                    SemanticError::Invalid(format!(
                        "{} values do not fill the image",
                        self.values.len()
                    ))
                },
            )?;
        let mut out = Cursor::new(Vec::new());
        DynamicImage::ImageLuma16(img)
            .write_to(&mut out, ImageFormat::Png)
            .map_err(|e| file_error(path, format!("cannot encode the semantic map: {e}")))?;
        Ok(out.into_inner())
    }

    /// Writes the PNG to `path` atomically (`crate::write_bytes_atomic`), creating its
    /// directory if needed.
    ///
    /// # Errors
    /// [`SemanticError::File`] if the directory cannot be made, [`SemanticError::Write`]
    /// if the file cannot be written.
    pub fn write(&self, path: &Path) -> Result<(), SemanticError> {
        let bytes = self.encode_png(path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| {
                file_error(
                    path,
                    format!("cannot create the directory {}: {e}", dir.display()),
                )
            })?;
        }
        crate::write_bytes_atomic(path, &bytes)?;
        Ok(())
    }

    /// Reads the map of `r` (resolved against `scenes_file`).
    ///
    /// # Errors
    /// [`SemanticError::File`] naming the PNG: unreadable, not a PNG, not 16-bit grey, or
    /// not the size that `r.classes` and [`GRID`] give.
    pub fn read(r: &SemanticRef, scenes_file: &Path) -> Result<Self, SemanticError> {
        let path = r.resolve(scenes_file);
        let bytes =
            std::fs::read(&path).map_err(|e| file_error(&path, format!("cannot read: {e}")))?;
        let img = image::load_from_memory_with_format(&bytes, ImageFormat::Png)
            .map_err(|e| file_error(&path, format!("not a readable PNG: {e}")))?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        check_layout(w, h, img.color(), r.classes.len()).map_err(|m| file_error(&path, m))?;
        let DynamicImage::ImageLuma16(buf) = img else {
            return Err(file_error(&path, "expected a 16-bit grey PNG".into()));
        };
        Ok(SemanticMap {
            classes: r.classes.clone(),
            values: buf.into_raw(),
        })
    }
}

fn file_error(path: &Path, message: String) -> SemanticError {
    SemanticError::File {
        path: path.to_path_buf(),
        message,
    }
}

/// Whether a `w` x `h` image of `color` holds `classes` planes of [`GRID`].
fn check_layout(w: usize, h: usize, color: image::ColorType, classes: usize) -> Result<(), String> {
    let [rows, cols] = GRID;
    let expected = format!(
        "expected a 16-bit grey PNG {cols} x {} ({classes} class plane(s) of {rows} x {cols} stacked vertically)",
        classes * rows
    );
    if color != image::ColorType::L16 {
        return Err(format!("{expected}, found {color:?} pixels"));
    }
    if w != cols || h != classes * rows {
        let found = if w == cols && h.is_multiple_of(rows) {
            format!("{w} x {h} ({} planes)", h / rows)
        } else {
            format!("{w} x {h}")
        };
        return Err(format!("{expected}, found {found}"));
    }
    Ok(())
}

/// Checks the header of the PNG at `path` (exists, 16-bit grey, the size for `classes`
/// planes) without decoding the pixels. The message names the path as given.
pub(crate) fn check_file(path: &Path, shown: &str, classes: usize) -> Result<(), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open {shown}: {e}"))?;
    let decoder = ImageReader::with_format(std::io::BufReader::new(file), ImageFormat::Png)
        .into_decoder()
        .map_err(|e| format!("{shown}: not a readable PNG: {e}"))?;
    let (w, h) = decoder.dimensions();
    check_layout(w as usize, h as usize, decoder.color_type(), classes)
        .map_err(|m| format!("{shown}: {m}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn quantises_and_round_trips_through_the_png() {
        let plane = GRID[0] * GRID[1];
        let mut probs = vec![0.0f32; 2 * plane];
        probs[0] = 1.0;
        probs[1] = 0.5;
        probs[plane + 7] = 1.5; // clipped
        probs[plane + 8] = -0.1; // clipped
        probs[plane + 9] = 1.0 / 3.0;
        let map = SemanticMap::from_probabilities(classes(&["car", "bus"]), &probs)
            .expect("valid probabilities");
        let p0 = map.plane(0).expect("plane 0");
        assert_eq!((p0[0], p0[1], p0[2]), (65535, 32768, 0)); // 32767.5 rounds up
        let p1 = map.plane(1).expect("plane 1");
        assert_eq!((p1[7], p1[8], p1[9]), (65535, 0, 21845));
        assert!(map.plane(2).is_none());
        assert!((SemanticMap::probability(p1[9]) - 1.0 / 3.0).abs() < 1e-5);

        let dir = tempfile::tempdir().expect("tempdir");
        let scenes = dir.path().join("pred.jsonl");
        let r = SemanticRef {
            path: "pred.semantic/t.png".into(),
            classes: classes(&["car", "bus"]),
        };
        map.write(&r.resolve(&scenes)).expect("write");
        assert_eq!(check_file(&r.resolve(&scenes), &r.path, 2), Ok(()));
        let back = SemanticMap::read(&r, &scenes).expect("read back");
        assert_eq!(back, map);
    }

    #[test]
    fn bad_input_is_named() {
        let plane = GRID[0] * GRID[1];
        let e = SemanticMap::from_probabilities(classes(&["car"]), &[0.0; 3]).map(|_| ());
        assert_eq!(
            e.map_err(|e| e.to_string()),
            Err("semantic map: 3 values for 1 classes of 196 x 200 cells (expected 39200)".into())
        );
        let mut probs = vec![0.0f32; 2 * plane];
        probs[plane + 5] = f32::NAN;
        let e = SemanticMap::from_probabilities(classes(&["car", "bus"]), &probs).map(|_| ());
        assert_eq!(
            e.map_err(|e| e.to_string()),
            Err("semantic map: class \"bus\", cell 5: probability NaN is not finite".into())
        );

        let dir = tempfile::tempdir().expect("tempdir");
        let scenes = dir.path().join("pred.jsonl");
        let r = SemanticRef {
            path: "m/t.png".into(),
            classes: classes(&["car", "bus", "truck"]),
        };
        let path = r.resolve(&scenes);
        assert!(check_file(&path, &r.path, 3).is_err_and(|m| m.starts_with("cannot open m/t.png")));
        // A two-plane map read as three planes.
        let two = SemanticMap::from_probabilities(classes(&["car", "bus"]), &vec![0.0; 2 * plane])
            .expect("valid");
        two.write(&path).expect("write");
        let expected = "m/t.png: expected a 16-bit grey PNG 200 x 588 (3 class plane(s) of 196 x 200 stacked vertically), found 200 x 392 (2 planes)";
        assert_eq!(check_file(&path, &r.path, 3), Err(expected.to_owned()));
        let e = SemanticMap::read(&r, &scenes)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            e.as_ref()
                .is_err_and(|m| m.ends_with("found 200 x 392 (2 planes)")),
            "{e:?}"
        );
        // An 8-bit PNG.
        let grey = image::GrayImage::new(200, 588);
        grey.save_with_format(&path, ImageFormat::Png)
            .expect("save");
        assert!(check_file(&path, &r.path, 3).is_err_and(|m| m.ends_with("found L8 pixels")));
        // Not a PNG at all.
        std::fs::write(&path, b"not an image").expect("write");
        assert!(
            check_file(&path, &r.path, 3)
                .is_err_and(|m| m.starts_with("m/t.png: not a readable PNG"))
        );
    }
}
