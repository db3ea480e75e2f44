//! The HTML report of `bevgraph eval --report` and `bevgraph demo`: per-sample metrics,
//! the samples to draw with their camera images, then [`::report::write_report`].

use std::collections::HashMap;
use std::path::Path;

use ::report::{
    CameraView, PaperNumbers, ReportFiles, ReportPage, SampleSection, SampleView, rank_samples,
};
use anyhow::{Context, Result};
use dataset::Dataset;
use eval::per_sample::{SampleMetrics, evaluate_per_sample};
use eval::{EvalOptions, Protocol, Report};
use geom::{Mask, Roi};
use scene::Scene;
use viz::Ground;

/// Samples a report draws by default (the best half and the worst half).
pub const DEFAULT_REPORT_SAMPLES: usize = 12;

/// What a report is made of.
pub struct ReportInputs<'a> {
    /// Page title.
    pub title: String,
    /// Provenance lines (what, value).
    pub about: Vec<(String, String)>,
    /// Prominent remarks.
    pub notes: Vec<String>,
    /// What the numbers were measured on.
    pub our_dataset: String,
    /// The GT scenes.
    pub gt: &'a [Scene],
    /// Their visibility masks (empty, or one per GT scene).
    pub visibility: &'a [Option<Mask>],
    /// The predictions.
    pub pred: &'a [Scene],
    /// The dataset the GT comes from, for the camera images (`None`: BEV pictures only).
    pub dataset: Option<&'a Dataset>,
    /// The stsu protocol the per-sample metrics use, with its report (`None`: no stsu
    /// tables and no per-sample metrics).
    pub stsu: Option<(&'a Protocol, &'a Report)>,
    /// The OpenLane-V2 report.
    pub openlane: Option<&'a Report>,
    /// Evaluation options (missing predictions, threads).
    pub opts: &'a EvalOptions,
    /// How many samples to draw.
    pub cap: usize,
}

/// Writes `dir/index.html` and its pictures.
pub fn write(dir: &Path, r: &ReportInputs<'_>) -> Result<ReportFiles> {
    write_with_maps(dir, r, None)
}

/// [`write`], the drawn predictions with their refined semantic maps, read relative to
/// `predictions` (the file they came from).
pub fn write_with_maps(
    dir: &Path,
    r: &ReportInputs<'_>,
    predictions: Option<&Path>,
) -> Result<ReportFiles> {
    let per: Vec<SampleMetrics> = match r.stsu {
        Some((protocol, _)) => evaluate_per_sample(r.gt, r.pred, r.visibility, protocol, r.opts)
            .context("per-sample metrics for the report")?,
        None => Vec::new(),
    };
    let ranking = rank_samples(&per, r.cap);
    let pred_by_token: HashMap<&str, &Scene> =
        r.pred.iter().map(|p| (p.token.as_str(), p)).collect();
    let records: HashMap<&str, &dataset::SampleRecord> = r
        .dataset
        .iter()
        .flat_map(|d| d.samples.iter().map(|s| (s.token.as_str(), s)))
        .collect();
    let view = |i: usize| -> Result<SampleView<'_>> {
        let m = &per[i];
        let gt = &r.gt[m.index];
        let camera = match (r.dataset, records.get(gt.token.as_str())) {
            (Some(ds), Some(rec)) => {
                let path = ds.image_path(rec);
                let image = image::open(&path)
                    .with_context(|| format!("{}: cannot read the image", path.display()))?
                    .to_rgb8();
                Some(CameraView {
                    image,
                    camera: rec.camera,
                    ground: Ground {
                        height: rec.camera_height,
                        pitch: rec.pitch,
                        roll: rec.roll,
                    },
                })
            }
            _ => None,
        };
        let pred = pred_by_token.get(gt.token.as_str()).copied();
        let semantic = match (predictions, pred.and_then(|p| p.semantic.as_ref())) {
            (Some(file), Some(map)) => Some(scene::SemanticMap::read(map, file)?),
            _ => None,
        };
        Ok(SampleView {
            metrics: m,
            gt,
            pred,
            visibility: r.visibility.get(m.index).and_then(Option::as_ref),
            camera,
            semantic,
        })
    };
    let best = ranking
        .best
        .iter()
        .map(|&i| view(i))
        .collect::<Result<Vec<_>>>()?;
    let worst = ranking
        .worst
        .iter()
        .map(|&i| view(i))
        .collect::<Result<Vec<_>>>()?;
    let mut sections = Vec::new();
    if !best.is_empty() {
        sections.push(SampleSection {
            title: format!("Best {} by M-F", best.len()),
            samples: best,
        });
    }
    if !worst.is_empty() {
        sections.push(SampleSection {
            title: format!("Worst {} by M-F (worst first)", worst.len()),
            samples: worst,
        });
    }
    let paper = PaperNumbers::stsu_iccv2021();
    let page = ReportPage {
        title: r.title.clone(),
        about: r.about.clone(),
        notes: r.notes.clone(),
        our_dataset: r.our_dataset.clone(),
        stsu: r.stsu.map(|(_, rep)| rep),
        openlane: r.openlane,
        paper: &paper,
        per_sample: &per,
        ranking: &ranking,
        sections,
        roi: r.dataset.map_or_else(Roi::default, Dataset::roi),
    };
    ::report::write_report(dir, &page)
        .with_context(|| format!("writing the report into {}", dir.display()))
}

/// Prints the headline numbers as the report shows them.
pub fn print_headline(stsu: Option<&Report>, openlane: Option<&Report>) {
    let heads = ::report::headline(stsu, openlane);
    let width = heads.iter().map(|h| h.name.len()).max().unwrap_or(0);
    for h in heads {
        crate::outln!("  {:<width$}  {:>6} %  {}", h.name, h.value, h.what);
    }
}
