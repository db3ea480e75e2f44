//! `bevgraph viz`: pictures of scenes — the predicted BEV (junctions merged), the ground
//! truth beside it, and the camera image with the scene projected onto it. Also the
//! previews of `bevgraph synth --preview`.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use dataset::{Dataset, SampleRecord, decode_mask_png};
use geom::{Mask, Roi};
use image::{RgbImage, RgbaImage};
use scene::{ClassList, ReadOptions, Scene};
use viz::{
    BevStyle, Ground, OverlayStyle, Selection, caption, caption_rgba, draw_bev,
    project_scene_onto_image, row, side_by_side,
};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph viz --scenes pred.jsonl --gt gt.jsonl --out viz/
  bevgraph viz --scenes pred.jsonl --dataset data/synth-val --out viz/ --limit 20
  bevgraph viz --scenes data/synth/samples-gt.jsonl --out viz-gt/

Each scene becomes OUT/<token>.png: the camera image with the scene projected (with
--dataset), the scene's BEV (junctions merged, lanes with score > 0.3, objects with
score >= 0.3) and the ground truth's BEV (with --gt, or from --dataset). Green dots mark
where a centerline starts, red dots where it ends; a box's line from its centre marks its
heading. A prediction with a refined semantic map (`bevgraph predict` with a refinement
net) shows it under the boxes as a translucent class-coloured overlay.";

/// Arguments of `bevgraph viz`.
#[derive(Debug, Args)]
pub struct VizArgs {
    /// The scenes to draw (predictions or ground truth; JSON Lines or JSON), read as
    /// predictions.
    #[arg(long, value_name = "FILE")]
    pub scenes: PathBuf,
    /// Ground-truth scenes, paired by token, drawn beside each scene (with their
    /// visibility masks). Without it the ground truth comes from --dataset, if given.
    #[arg(long, value_name = "FILE")]
    pub gt: Option<PathBuf>,
    /// A dataset directory: its camera images (the scene is projected onto them), its ROI
    /// and its class list, and its ground truth when --gt is not given. Without it the ROI
    /// is the paper's and the classes the reference code's eight (the paper's six, trailer
    /// and construction_vehicle).
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Output directory (created if missing); existing pictures are replaced.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Draw at most the first N scenes.
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
}

/// Ground truth for a token: the scene and its visibility mask.
struct Truth {
    scene: Scene,
    mask: Option<Mask>,
}

pub fn run(a: &VizArgs) -> Result<()> {
    let dataset = a
        .dataset
        .as_deref()
        .map(|d| Dataset::open(d).with_context(|| format!("opening the dataset {}", d.display())))
        .transpose()?;
    // Without a dataset: the reference code's eight nuScenes classes, which include the
    // paper's six (and read the files `bevgraph eval` reads).
    let classes = dataset
        .as_ref()
        .map_or_else(ClassList::nuscenes_reference, |d| d.classes.clone());
    let roi = dataset.as_ref().map_or_else(Roi::default, Dataset::roi);
    let read = scene::read_scenes(&a.scenes, &ReadOptions::prediction(&classes))
        .with_context(|| format!("reading the scenes {}", a.scenes.display()))?;
    for w in &read.warnings {
        eprintln!("warning: {w}");
    }
    let records: HashMap<&str, &SampleRecord> = dataset
        .iter()
        .flat_map(|d| d.samples.iter().map(|r| (r.token.as_str(), r)))
        .collect();
    let truth = match (&a.gt, &dataset) {
        (Some(gt), _) => read_truth(gt, &classes, &roi)?,
        (None, Some(ds)) => dataset_truth(ds)?,
        (None, None) => HashMap::new(),
    };
    // Where the ground truth comes from, for the notes at the end.
    let truth_source = a.gt.as_deref().or(a.dataset.as_deref());

    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let scenes = &read.scenes[..a.limit.unwrap_or(usize::MAX).min(read.scenes.len())];
    let mut names = HashSet::new();
    let (mut without_truth, mut without_image) = (0usize, 0usize);
    for (k, s) in scenes.iter().enumerate() {
        let t = truth.get(s.token.as_str());
        if truth_source.is_some() && t.is_none() {
            without_truth += 1;
        }
        let record = records.get(s.token.as_str()).copied();
        if dataset.is_some() && record.is_none() {
            without_image += 1;
        }
        let mask = t.and_then(|t| t.mask.as_ref());
        let semantic = s
            .semantic
            .as_ref()
            .map(|m| scene::SemanticMap::read(m, &a.scenes))
            .transpose()?;
        let pred_style = BevStyle {
            visibility: mask,
            camera: record.map(|r| r.camera),
            semantic: semantic.as_ref(),
            ..BevStyle::predictions()
        };
        let mut panels = vec![draw_bev(s, &roi, &pred_style)];
        caption_rgba(&mut panels[0], "pred");
        if let Some(t) = t {
            let style = BevStyle {
                visibility: mask,
                camera: record.map(|r| r.camera),
                ..BevStyle::default()
            };
            let mut gt = draw_bev(&t.scene, &roi, &style);
            caption_rgba(&mut gt, "GT");
            panels.push(gt);
        }
        let picture = match (record, &dataset) {
            (Some(r), Some(ds)) => {
                let style = OverlayStyle {
                    selection: Selection::predictions(),
                    ..OverlayStyle::default()
                };
                let cam = camera_picture(ds, r, s, &style)?;
                side_by_side(&cam, &panels)
            }
            _ => row(&panels.iter().map(opaque).collect::<Vec<_>>()),
        };
        let mut name = file_stem(&s.token);
        if !names.insert(name.clone()) {
            name = format!("{name}-{k}");
            names.insert(name.clone());
        }
        write_png(&a.out.join(format!("{name}.png")), &picture)?;
    }
    crate::outln!(
        "wrote {} picture{} to {}",
        scenes.len(),
        if scenes.len() == 1 { "" } else { "s" },
        a.out.display()
    );
    if let (Some(src), true) = (truth_source, without_truth > 0) {
        eprintln!(
            "note: {without_truth} of {} scenes have no ground truth (by token) in {}",
            scenes.len(),
            src.display()
        );
    }
    if let (Some(dir), true) = (&a.dataset, without_image > 0) {
        eprintln!(
            "note: {without_image} of {} scenes have no sample (by token) in the dataset {}",
            scenes.len(),
            dir.display()
        );
    }
    Ok(())
}

fn opaque(img: &RgbaImage) -> RgbImage {
    // BEV pictures are opaque: dropping alpha loses nothing.
    RgbImage::from_fn(img.width(), img.height(), |x, y| {
        let [r, g, b, _] = img.get_pixel(x, y).0;
        image::Rgb([r, g, b])
    })
}

/// Ground-truth scenes of a file, by token, with their visibility masks (paths relative to
/// the file).
fn read_truth(path: &Path, classes: &ClassList, roi: &Roi) -> Result<HashMap<String, Truth>> {
    let read = scene::read_scenes(path, &ReadOptions::ground_truth(classes))
        .with_context(|| format!("reading the ground truth {}", path.display()))?;
    let mut out = HashMap::new();
    for s in read.scenes {
        let mask = match s.visibility_path(path) {
            Some(p) => {
                let bytes = std::fs::read(&p).with_context(|| {
                    format!(
                        "{}: cannot read the visibility mask of scene {:?} ({})",
                        p.display(),
                        s.token,
                        path.display()
                    )
                })?;
                let mask = decode_mask_png(&bytes, roi.rows(), roi.cols())
                    .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
                Some(mask)
            }
            None => None,
        };
        out.insert(s.token.clone(), Truth { scene: s, mask });
    }
    Ok(out)
}

/// The ground truth of a dataset, by token.
fn dataset_truth(ds: &Dataset) -> Result<HashMap<String, Truth>> {
    ds.samples
        .iter()
        .map(|r| {
            let mask = ds.load_mask(r)?;
            Ok((
                r.token.clone(),
                Truth {
                    scene: r.scene.clone(),
                    mask,
                },
            ))
        })
        .collect()
}

/// The sample's camera image with `scene` projected onto the ground, captioned with the
/// token.
fn camera_picture(
    ds: &Dataset,
    record: &SampleRecord,
    scene: &Scene,
    style: &OverlayStyle,
) -> Result<RgbImage> {
    let path = ds.image_path(record);
    let mut img = image::open(&path)
        .with_context(|| format!("{}: cannot read the image", path.display()))?
        .to_rgb8();
    let ground = Ground {
        height: record.camera_height,
        pitch: record.pitch,
        roll: record.roll,
    };
    project_scene_onto_image(&mut img, scene, &record.camera, &ground, style);
    caption(&mut img, &record.token);
    Ok(img)
}

/// The preview of one dataset sample: its camera image with the GT projected, beside the
/// BEV of its GT with its visibility mask.
pub(crate) fn sample_preview(ds: &Dataset, record: &SampleRecord) -> Result<RgbImage> {
    let cam = camera_picture(ds, record, &record.scene, &OverlayStyle::default())?;
    let mask = ds.load_mask(record)?;
    let style = BevStyle {
        visibility: mask.as_ref(),
        camera: Some(record.camera),
        ..BevStyle::default()
    };
    let mut bev = draw_bev(&record.scene, &ds.roi(), &style);
    caption_rgba(&mut bev, "GT");
    Ok(side_by_side(&cam, &[bev]))
}

/// A file name for a token: letters, digits, `-`, `_` and `.` kept, anything else `_`
/// (and never `.` or `..`, nor empty).
pub(crate) fn file_stem(token: &str) -> String {
    let s: String = token
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.chars().all(|c| c == '.') {
        format!("scene{}", s.replace('.', "_"))
    } else {
        s
    }
}

/// Encodes `img` as PNG and writes it atomically.
pub(crate) fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode the picture", path.display()))?;
    scene::write_bytes_atomic(path, &bytes.into_inner())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_stems() {
        assert_eq!(file_stem("synth-00000003-000001"), "synth-00000003-000001");
        assert_eq!(file_stem("a/b c"), "a_b_c");
        assert_eq!(file_stem(".."), "scene__");
        assert_eq!(file_stem(""), "scene");
    }
}
