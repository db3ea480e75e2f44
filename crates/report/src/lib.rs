//! The HTML report of an evaluation: `DIR/index.html` and its pictures in `DIR/img/`.
//!
//! One page, no script and no network: the metrics tables (lanes, connectivity with its
//! diagnostics, objects per class, OpenLane-V2) beside the paper's published numbers
//! ([`PaperNumbers`], clearly labelled as nuScenes numbers), the precision / recall vs
//! threshold curves of the paper's Fig. 7 as inline SVG, and per drawn sample: the camera
//! image with the predicted lanes and boxes projected onto it, the ground-truth and the
//! predicted BEV side by side (green starts, red ends, predicted junctions merged) and the
//! sample's own metrics ([`eval::per_sample`]). The best and the worst samples by M-F come
//! first ([`rank_samples`]). Pictures are files beside the page, linked by relative paths,
//! so the directory opens from `file://` and can be moved as a whole.
//!
//! [`headline`] gives the few numbers at the top of the page, formatted as the page shows
//! them, so that a command can print exactly what the report says.

mod html;
mod paper;
mod rank;
mod svg;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use eval::Report;
use eval::per_sample::SampleMetrics;
use geom::{Mask, Pinhole, Roi};
use image::{RgbImage, RgbaImage};
use scene::Scene;

pub use html::escape;
pub use paper::{PaperError, PaperLanes, PaperNumbers, PaperObjects};
pub use rank::{Ranking, rank_samples};

use html::{Row, table};
use svg::{Chart, Series};
use viz::{BevStyle, Ground, OverlayStyle, Selection, draw_bev, project_scene_onto_image};

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The output directory could not be created.
    #[error("{}: cannot create the report directory: {source}", path.display())]
    Dir {
        /// The directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A picture could not be encoded.
    #[error("{}: cannot encode the picture: {message}", path.display())]
    Encode {
        /// The picture's path.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] scene::SceneError),
}

/// A value in [0, 1] as the report shows it: percent with two decimals.
pub fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

/// One number at the top of the report.
#[derive(Clone, Debug, PartialEq)]
pub struct Headline {
    /// Short name, as in the paper's tables (`M-F`, `C-IoU`, ...).
    pub name: &'static str,
    /// The value as shown ([`pct`]).
    pub value: String,
    /// What it is, in a few words.
    pub what: &'static str,
}

/// The headline numbers of an stsu report and, if given, an OpenLane-V2 report.
pub fn headline(stsu: Option<&Report>, openlane: Option<&Report>) -> Vec<Headline> {
    let mut out = Vec::new();
    let mut push = |name, v: f64, what| {
        out.push(Headline {
            name,
            value: pct(v),
            what,
        })
    };
    if let Some(l) = stsu.and_then(|r| r.lanes.as_ref()) {
        push("M-Pre", l.m_precision, "lane point precision");
        push("M-Rec", l.m_recall, "lane point recall");
        push("M-F", l.m_f, "F of M-Pre and M-Rec");
        push("Detect", l.detection, "GT lanes matched");
    }
    if let Some(c) = stsu.and_then(|r| r.connectivity.as_ref()) {
        push("C-IoU", c.iou, "connectivity (stsu-v1)");
        if let Some(s) = &c.strict {
            push("C-IoU strict", s.iou, "true GT edges only");
        }
    }
    if let Some(o) = stsu.and_then(|r| r.objects.as_ref()) {
        push("mIoU", o.miou, "objects, mean over classes");
        if let Some(r) = &o.refined {
            push("mIoU refined", r.miou, "the refinement net's semantic map");
        }
    }
    if let Some(ol) = openlane.and_then(|r| r.openlane.as_ref()) {
        push("DET_l", ol.det_l, "OpenLane-V2 lane AP");
        push("TOP_ll", ol.top_ll, "OpenLane-V2 topology");
    }
    out
}

/// The camera picture of a sample: its image and where it was taken from.
pub struct CameraView {
    /// The camera image at its own size.
    pub image: RgbImage,
    /// The camera's intrinsics at that size.
    pub camera: Pinhole,
    /// The ground plane under the camera.
    pub ground: Ground,
}

/// One sample to draw.
pub struct SampleView<'a> {
    /// Its metrics.
    pub metrics: &'a SampleMetrics,
    /// Its ground truth.
    pub gt: &'a Scene,
    /// Its prediction (`None`: it had none).
    pub pred: Option<&'a Scene>,
    /// The GT visibility mask.
    pub visibility: Option<&'a Mask>,
    /// The camera image (`None`: BEV only, e.g. a GT file without images).
    pub camera: Option<CameraView>,
    /// The prediction's refined semantic map, drawn over its BEV.
    pub semantic: Option<scene::SemanticMap>,
}

/// A group of drawn samples under one heading.
pub struct SampleSection<'a> {
    /// Heading.
    pub title: String,
    /// The samples, in order.
    pub samples: Vec<SampleView<'a>>,
}

/// Everything the report shows.
pub struct ReportPage<'a> {
    /// The page title.
    pub title: String,
    /// Provenance, shown under the title: (what, value), e.g. ("model", "models/demo").
    pub about: Vec<(String, String)>,
    /// Remarks shown prominently (e.g. that the model is untrained).
    pub notes: Vec<String>,
    /// What our numbers were measured on, e.g. "synthetic validation set, 40 samples".
    pub our_dataset: String,
    /// The stsu-v1 report.
    pub stsu: Option<&'a Report>,
    /// The OpenLane-V2 report.
    pub openlane: Option<&'a Report>,
    /// The published numbers to show beside ours.
    pub paper: &'a PaperNumbers,
    /// Every sample's metrics, for the full table.
    pub per_sample: &'a [SampleMetrics],
    /// How the drawn samples were picked (for the text).
    pub ranking: &'a Ranking,
    /// The drawn samples.
    pub sections: Vec<SampleSection<'a>>,
    /// The BEV region of interest.
    pub roi: Roi,
}

/// What [`write_report`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportFiles {
    /// `DIR/index.html`.
    pub index: PathBuf,
    /// The pictures, relative to DIR.
    pub pictures: Vec<String>,
}

const CSS: &str = r#"
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1280px;padding:0 20px 40px;color:#1b1d22;background:#fafafa}
h1{margin:24px 0 4px;font-size:26px}h2{margin:32px 0 8px;border-bottom:2px solid #ddd;padding-bottom:4px}h3{margin:0 0 4px;font-size:16px}
.lead{margin:0 0 10px;color:#444}
dl.about{display:grid;grid-template-columns:max-content 1fr;gap:2px 14px;margin:8px 0;font-size:13px;color:#333}
dl.about dt{font-weight:600}dl.about dd{margin:0;font-family:ui-monospace,monospace;word-break:break-all}
.note{background:#fff6d6;border-left:4px solid #e0b000;padding:8px 12px;margin:10px 0}
.cards{display:flex;flex-wrap:wrap;gap:10px}
.card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:8px 14px;min-width:110px}
.card .v{font-size:24px;font-weight:650}.card .n{font-weight:600}.card .w{font-size:12px;color:#666}
table{border-collapse:collapse;margin:8px 0 14px;background:#fff;font-variant-numeric:tabular-nums}
caption{text-align:left;font-weight:600;padding:4px 0;caption-side:top}
th,td{border:1px solid #ddd;padding:4px 9px;text-align:right}thead th{background:#f0f1f4}
tbody th{text-align:left;font-weight:500}
tr.ours{background:#e6f2ff;font-weight:650}tr.ours th{font-weight:650}tr.paper{color:#555}
.charts{display:flex;flex-wrap:wrap;gap:16px}
svg.chart{background:#fff;border:1px solid #ddd}svg .tick{font-size:11px;fill:#444}svg .axis{font-size:12px;fill:#222}
svg .chart-title{font-size:13px;font-weight:600;fill:#222}svg .legend{font-size:12px;fill:#222}
.legend-row{display:flex;flex-wrap:wrap;gap:6px 18px;align-items:center;margin:6px 0 14px;font-size:13px}
.sw{display:inline-block;width:12px;height:12px;border-radius:6px;vertical-align:-1px;margin-right:5px;border:1px solid #0003}
.sw.box{border-radius:2px}
article.sample{background:#fff;border:1px solid #ddd;border-radius:6px;padding:10px 12px;margin:12px 0}
.metrics{font-size:13px;margin:0 0 8px;color:#333;font-variant-numeric:tabular-nums}
.metrics b{color:#000}
.pictures{display:flex;flex-wrap:wrap;gap:8px;align-items:flex-start}
figure{margin:0}figure img{display:block;height:300px;width:auto;max-width:100%;object-fit:contain;background:#111}
figcaption{font-size:12px;color:#555;padding-top:2px}
details{margin:10px 0}summary{cursor:pointer;font-weight:600}
footer{margin-top:30px;font-size:12px;color:#777}
"#;

/// Writes `dir/index.html` and the pictures of the drawn samples (`dir/img/`).
pub fn write_report(dir: &Path, page: &ReportPage<'_>) -> Result<ReportFiles, ReportError> {
    let img_dir = dir.join("img");
    std::fs::create_dir_all(&img_dir).map_err(|source| ReportError::Dir {
        path: img_dir.clone(),
        source,
    })?;
    let views: Vec<&SampleView<'_>> = page.sections.iter().flat_map(|s| &s.samples).collect();
    let pictures = draw_all(dir, &views, &page.roi)?;
    let html = render(page, &pictures);
    let index = dir.join("index.html");
    scene::write_bytes_atomic(&index, html.as_bytes())?;
    Ok(ReportFiles {
        index,
        pictures: pictures
            .iter()
            .flat_map(|p| p.camera.iter().chain([&p.gt, &p.pred]).cloned())
            .collect(),
    })
}

/// The pictures of one sample, relative to the report's directory.
struct Pictures {
    camera: Option<String>,
    gt: String,
    pred: String,
    size_camera: (u32, u32),
    size_bev: (u32, u32),
}

fn draw_all(
    dir: &Path,
    views: &[&SampleView<'_>],
    roi: &Roi,
) -> Result<Vec<Pictures>, ReportError> {
    let n = views.len();
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .clamp(1, n.max(1));
    let chunk = n.div_ceil(threads).max(1);
    let parts: Vec<Result<Vec<Pictures>, ReportError>> = std::thread::scope(|s| {
        let handles: Vec<_> = views
            .chunks(chunk)
            .map(|part| s.spawn(move || part.iter().map(|v| draw_one(dir, v, roi)).collect()))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut out = Vec::with_capacity(n);
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

fn draw_one(dir: &Path, v: &SampleView<'_>, roi: &Roi) -> Result<Pictures, ReportError> {
    let stem = format!("img/sample-{:05}", v.metrics.index);
    let empty = Scene::new(v.metrics.token.clone());
    let pred = v.pred.unwrap_or(&empty);
    let camera = v.camera.as_ref().map(|c| c.camera);
    let gt_style = BevStyle {
        visibility: v.visibility,
        camera,
        ..BevStyle::default()
    };
    let pred_style = BevStyle {
        visibility: v.visibility,
        camera,
        semantic: v.semantic.as_ref(),
        ..BevStyle::predictions()
    };
    let gt_bev = draw_bev(v.gt, roi, &gt_style);
    let pred_bev = draw_bev(pred, roi, &pred_style);
    let size_bev = gt_bev.dimensions();
    let gt = format!("{stem}-gt.png");
    let pred_name = format!("{stem}-pred.png");
    write_png(&dir.join(&gt), &gt_bev)?;
    write_png(&dir.join(&pred_name), &pred_bev)?;
    let (camera_name, size_camera) = match &v.camera {
        Some(c) => {
            let mut img = c.image.clone();
            let style = OverlayStyle {
                selection: Selection::predictions(),
                ..OverlayStyle::default()
            };
            project_scene_onto_image(&mut img, pred, &c.camera, &c.ground, &style);
            let name = format!("{stem}-camera.jpg");
            write_jpeg(&dir.join(&name), &img)?;
            (Some(name), img.dimensions())
        }
        None => (None, (0, 0)),
    };
    Ok(Pictures {
        camera: camera_name,
        gt,
        pred: pred_name,
        size_camera,
        size_bev,
    })
}

fn write_png(path: &Path, img: &RgbaImage) -> Result<(), ReportError> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| ReportError::Encode {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(scene::write_bytes_atomic(path, &bytes.into_inner())?)
}

fn write_jpeg(path: &Path, img: &RgbImage) -> Result<(), ReportError> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 88)
        .encode_image(img)
        .map_err(|e| ReportError::Encode {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(scene::write_bytes_atomic(path, &bytes)?)
}

fn opt_pct(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), pct)
}

fn paper_value(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.1}"))
}

fn short_class(class: &str) -> &str {
    match class {
        "pedestrian" => "ped",
        "motorcycle" => "motor",
        "bicycle" => "bike",
        "construction_vehicle" => "constr",
        other => other,
    }
}

fn render(page: &ReportPage<'_>, pictures: &[Pictures]) -> String {
    let mut s = String::with_capacity(64 * 1024);
    let _ = write!(
        s,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width,initial-scale=1\"><title>{}</title><style>{CSS}</style></head><body>\n",
        escape(&page.title)
    );
    let _ = write!(
        s,
        "<header><h1>{}</h1><p class=\"lead\">One front-camera image in, a bird's-eye-view lane graph (Bezier centerlines with successor edges) and the objects on the ground out, scored with the metrics of Can et al., ICCV 2021.</p>",
        escape(&page.title)
    );
    if !page.about.is_empty() {
        s.push_str("<dl class=\"about\">");
        for (k, v) in &page.about {
            let _ = write!(s, "<dt>{}</dt><dd>{}</dd>", escape(k), escape(v));
        }
        s.push_str("</dl>");
    }
    for n in &page.notes {
        let _ = write!(s, "<p class=\"note\">{}</p>", escape(n));
    }
    s.push_str("</header>\n");

    let heads = headline(page.stsu, page.openlane);
    if !heads.is_empty() {
        s.push_str("<section id=\"headline\"><h2>Headline</h2><div class=\"cards\">");
        for h in &heads {
            let _ = write!(
                s,
                "<div class=\"card\"><div class=\"n\">{}</div><div class=\"v\">{}</div><div class=\"w\">{}</div></div>",
                escape(h.name),
                escape(&h.value),
                escape(h.what)
            );
        }
        let _ = writeln!(
            s,
            "</div><p>Values in %, as in the paper's tables; measured on {}.</p></section>",
            escape(&page.our_dataset)
        );
    }
    let comparison = format!(
        "Our row: {}. Grey rows: the paper's published numbers ({}, {}): a different dataset, shown as a reference point, not a like-for-like comparison.",
        page.our_dataset, page.paper.source, page.paper.dataset
    );
    if let Some(r) = page.stsu {
        lanes_section(&mut s, r, page.paper, &comparison);
        objects_section(&mut s, r, page.paper, &comparison);
    }
    if let Some(ol) = page.openlane.and_then(|r| r.openlane.as_ref()) {
        s.push_str("<section id=\"openlane\"><h2>OpenLane-V2 lane metrics</h2>");
        let mut header = vec!["", "DET_l", "TOP_ll"];
        let labels: Vec<String> = (1..=ol.det_l_per_threshold.len())
            .map(|k| format!("DET_l @{k}"))
            .collect();
        header.extend(labels.iter().map(String::as_str));
        let mut cells = vec![pct(ol.det_l), pct(ol.top_ll)];
        cells.extend(ol.det_l_per_threshold.iter().map(|v| pct(*v)));
        s.push_str(&table(
            "openlane-table",
            "DET_l: lane AP by discrete Fréchet distance, averaged over the thresholds; TOP_ll: lane-lane topology AP (OpenLane-V2). The paper reports neither.",
            &header,
            &[Row {
                label: "bevgraph (this run)".into(),
                cells,
                class: "ours",
            }],
        ));
        let _ = writeln!(
            s,
            "<p>{} samples, {} without GT lanes; {} GT and {} predicted lanes. DET_l @k is the AP at the k-th Fréchet threshold of the protocol (1, 2, 3 m in openlane-v2).</p></section>",
            ol.samples, ol.samples_without_gt, ol.gt_lanes, ol.pred_lanes
        );
    }
    samples_section(&mut s, page, pictures);
    s.push_str("<footer>Written by bevgraph. No scripts, no network: the pictures are the files in img/ beside this page.</footer>\n</body></html>\n");
    s
}

fn lanes_section(s: &mut String, r: &Report, paper: &PaperNumbers, comparison: &str) {
    let (Some(l), conn) = (r.lanes.as_ref(), r.connectivity.as_ref()) else {
        return;
    };
    s.push_str("<section id=\"lanes\"><h2>Lane graph</h2>");
    let _ = write!(s, "<p>{}</p>", escape(comparison));
    let mut rows = vec![Row {
        label: "bevgraph (this run)".into(),
        cells: vec![
            pct(l.m_precision),
            pct(l.m_recall),
            pct(l.m_f),
            pct(l.detection),
            opt_pct(conn.map(|c| c.precision)),
            opt_pct(conn.map(|c| c.recall)),
            opt_pct(conn.map(|c| c.iou)),
        ],
        class: "ours",
    }];
    for p in &paper.lanes {
        rows.push(Row {
            label: format!("paper {}: {}", p.table, p.method),
            cells: vec![
                paper_value(p.m_precision),
                paper_value(p.m_recall),
                "–".into(),
                paper_value(p.detection),
                paper_value(p.c_precision),
                paper_value(p.c_recall),
                paper_value(p.c_iou),
            ],
            class: "paper",
        });
    }
    let _ = write!(
        s,
        "{}",
        table(
            "lanes-table",
            &format!("Lane graph, protocol {} (values in %)", r.protocol),
            &[
                "", "M-Pre", "M-Rec", "M-F", "Detect", "C-Pre", "C-Rec", "C-IoU"
            ],
            &rows,
        )
    );
    let _ = write!(
        s,
        "<p>{} samples scored, {} skipped (no GT centerline). M-Pre / M-Rec: means over the thresholds below of the point precision / recall of matched centerlines; Detect: GT centerlines matched by at least one estimate ({} of {}).</p>",
        r.samples,
        r.skipped_no_gt,
        l.matched_gt,
        l.matched_gt + l.unmatched_gt
    );
    let xs = &l.thresholds;
    let chart = Chart {
        title: "Precision / recall vs threshold (as the paper's Fig. 7)",
        x_caption: "threshold, normalised BEV units (0.01 ≈ 0.5 m)",
        xs,
        series: vec![
            Series {
                name: "precision",
                colour: "#1f63b4",
                values: &l.precision,
                dashed: false,
            },
            Series {
                name: "recall",
                colour: "#d9480f",
                values: &l.recall,
                dashed: true,
            },
        ],
    };
    let _ = write!(s, "<div class=\"charts\" id=\"curves\">{}", chart.to_svg());
    // The same curves as numbers.
    let header: Vec<String> = xs.iter().map(|t| format!("{t}")).collect();
    let mut h: Vec<&str> = vec!["threshold"];
    h.extend(header.iter().map(String::as_str));
    let curve_rows = [
        Row {
            label: "precision".into(),
            cells: l.precision.iter().map(|v| pct(*v)).collect(),
            class: "",
        },
        Row {
            label: "recall".into(),
            cells: l.recall.iter().map(|v| pct(*v)).collect(),
            class: "",
        },
    ];
    let _ = write!(
        s,
        "<div>{}</div></div>",
        table("curves-table", "The curves' values (%)", &h, &curve_rows)
    );
    if let Some(c) = conn {
        let mut rows = vec![Row {
            label: r.protocol.clone(),
            cells: vec![
                pct(c.precision),
                pct(c.recall),
                pct(c.iou),
                pct(c.f),
                c.tp.to_string(),
                c.fp.to_string(),
                c.fn_.to_string(),
            ],
            class: "ours",
        }];
        if let Some(st) = &c.strict {
            rows.push(Row {
                label: "strict (true GT edges only)".into(),
                cells: vec![
                    pct(st.precision),
                    pct(st.recall),
                    pct(st.iou),
                    pct(st.f),
                    st.tp.to_string(),
                    st.fp.to_string(),
                    st.fn_.to_string(),
                ],
                class: "",
            });
        }
        let _ = write!(
            s,
            "{}",
            table(
                "connectivity-table",
                "Connectivity (values in %, counts of estimate pairs)",
                &["", "C-Pre", "C-Rec", "C-IoU", "C-F", "TP", "FP", "FN"],
                &rows,
            )
        );
        if let Some(b) = &c.tp_breakdown {
            let _ = write!(
                s,
                "<p id=\"tp-breakdown\">Where the {} TPs come from: <b>{}</b> true GT edges, <b>{}</b> self-pairs (a lane associated with itself) and <b>{}</b> pairs of estimates matched to the same GT lane. The reference code counts all three; the strict row counts only the true edges, which is why an untrained model can score a high stsu-v1 C-IoU.</p>",
                c.tp, b.edges, b.self_pairs, b.same_lane
            );
        }
    }
    s.push_str("</section>\n");
}

fn objects_section(s: &mut String, r: &Report, paper: &PaperNumbers, comparison: &str) {
    let Some(o) = r.objects.as_ref() else {
        return;
    };
    s.push_str("<section id=\"objects\"><h2>Objects</h2>");
    let _ = write!(s, "<p>{}</p>", escape(comparison));
    let mut header: Vec<&str> = vec![""];
    header.extend(o.classes.iter().map(|c| short_class(c)));
    header.push("mean");
    let mut cells: Vec<String> = o.iou.iter().map(|v| pct(*v)).collect();
    cells.push(pct(o.miou));
    let label = if o.refined.is_some() {
        "bevgraph (this run, raw boxes)"
    } else {
        "bevgraph (this run, no refinement net)"
    };
    let mut rows = vec![Row {
        label: label.into(),
        cells,
        class: "ours",
    }];
    if let Some(r) = &o.refined {
        let mut cells: Vec<String> = r.iou.iter().map(|v| pct(*v)).collect();
        cells.push(pct(r.miou));
        rows.push(Row {
            label: "bevgraph (this run, refinement net's semantic map)".into(),
            cells,
            class: "ours",
        });
    }
    for p in &paper.objects {
        let mut cells: Vec<String> = o
            .classes
            .iter()
            .map(|c| paper_value(p.iou.get(c).copied()))
            .collect();
        cells.push(format!("{:.1}", p.mean));
        rows.push(Row {
            label: format!("paper {}: {}", p.table, p.method),
            cells,
            class: "paper",
        });
    }
    let _ = write!(
        s,
        "{}",
        table(
            "objects-table",
            "Object IoU per class on the BEV grid, visible cells only (values in %)",
            &header,
            &rows,
        )
    );
    let i = &o.instance;
    let labels: Vec<String> = i.thresholds.iter().map(|t| format!("IoU ≥ {t}")).collect();
    let mut h: Vec<&str> = vec![""];
    h.extend(labels.iter().map(String::as_str));
    let inst_rows = [
        Row {
            label: "precision".into(),
            cells: i.precision.iter().map(|v| pct(*v)).collect(),
            class: "",
        },
        Row {
            label: "recall".into(),
            cells: i.recall.iter().map(|v| pct(*v)).collect(),
            class: "",
        },
    ];
    let chart = Chart {
        title: "Object precision / recall vs IoU threshold (as Fig. 8)",
        x_caption: "IoU threshold (Hungarian matching on box masks)",
        xs: &i.thresholds,
        series: vec![
            Series {
                name: "precision",
                colour: "#1f63b4",
                values: &i.precision,
                dashed: false,
            },
            Series {
                name: "recall",
                colour: "#d9480f",
                values: &i.recall,
                dashed: true,
            },
        ],
    };
    let _ = writeln!(
        s,
        "<div class=\"charts\">{}<div>{}</div></div></section>",
        chart.to_svg(),
        table(
            "instances-table",
            "Object instances, pooled over classes (values in %)",
            &h,
            &inst_rows
        )
    );
}

fn metrics_line(m: &SampleMetrics) -> String {
    let mut s = format!(
        "<b>M-F {}</b> · M-Pre {} · M-Rec {} · Detect {} · C-IoU {} (strict {}) · object IoU {} · lanes: {} GT, {} predicted · objects: {} GT, {} predicted",
        opt_pct(m.m_f),
        opt_pct(m.m_precision),
        opt_pct(m.m_recall),
        opt_pct(m.detection),
        opt_pct(m.c_iou),
        opt_pct(m.c_iou_strict),
        opt_pct(m.object_iou),
        m.gt_lanes,
        m.pred_lanes,
        m.gt_objects,
        m.pred_objects
    );
    if m.missing_prediction {
        s.push_str(" · <b>no prediction</b> (counted as empty)");
    }
    s
}

fn legend(s: &mut String, classes: &[String]) {
    let sw = |c: viz::palette::Rgb| format!("rgb({},{},{})", c[0], c[1], c[2]);
    s.push_str("<div class=\"legend-row\" id=\"legend\">");
    let _ = write!(
        s,
        "<span><span class=\"sw\" style=\"background:{}\"></span>centerline start</span><span><span class=\"sw\" style=\"background:{}\"></span>centerline end (traffic flows start → end)</span><span><span class=\"sw box\" style=\"background:{}\"></span>successor edge where an end and the next start do not meet</span>",
        sw(viz::palette::START),
        sw(viz::palette::END),
        sw(viz::palette::EDGE)
    );
    for c in classes {
        let _ = write!(
            s,
            "<span><span class=\"sw box\" style=\"background:{}\"></span>{}</span>",
            sw(viz::palette::class(c)),
            escape(c)
        );
    }
    s.push_str("</div>");
}

fn samples_section(s: &mut String, page: &ReportPage<'_>, pictures: &[Pictures]) {
    s.push_str("<section id=\"samples\"><h2>Samples</h2>");
    let rk = page.ranking;
    let drawn = rk.best.len() + rk.worst.len();
    let _ = write!(
        s,
        "<p>Ranked by their own M-F (each sample evaluated alone with the same protocol). Drawn: the {} best and the {} worst{}.{} Each row: the camera image with the <b>predicted</b> lanes and boxes projected onto the ground; the <b>ground truth</b> from above; the <b>prediction</b> from above (lanes with score &gt; 0.3, objects with score ≥ 0.3, junctions of associated lanes merged as in the paper's supplementary). Above: the 50 m × 49 m region in front of the camera, far at the top, 10 m grid, the camera's field of view as grey rays, the visible area lighter.</p>",
        rk.best.len(),
        rk.worst.len(),
        if rk.not_drawn > 0 {
            format!(" ({} more not drawn: see the full table)", rk.not_drawn)
        } else {
            String::new()
        },
        if rk.unranked.is_empty() {
            String::new()
        } else {
            format!(
                " {} sample(s) without a GT centerline are not ranked (the protocol skips them).",
                rk.unranked.len()
            )
        }
    );
    let classes = page
        .stsu
        .and_then(|r| r.objects.as_ref())
        .map(|o| o.classes.clone())
        .unwrap_or_default();
    legend(s, &classes);
    let mut k = 0;
    for section in &page.sections {
        let _ = write!(s, "<h3 class=\"group\">{}</h3>", escape(&section.title));
        for v in &section.samples {
            let Some(p) = pictures.get(k) else { break };
            k += 1;
            let m = v.metrics;
            let _ = write!(
                s,
                "<article class=\"sample\" id=\"sample-{}\"><h3>{}</h3><p class=\"metrics\">{}</p><div class=\"pictures\">",
                m.index,
                escape(&m.token),
                metrics_line(m)
            );
            if let Some(c) = &p.camera {
                let _ = write!(
                    s,
                    "<figure><img src=\"{}\" width=\"{}\" height=\"{}\" alt=\"camera image of {} with the predicted lanes and boxes\"><figcaption>camera, prediction projected</figcaption></figure>",
                    escape(c),
                    p.size_camera.0,
                    p.size_camera.1,
                    escape(&m.token)
                );
            }
            for (src, what) in [(&p.gt, "ground truth"), (&p.pred, "prediction")] {
                let _ = write!(
                    s,
                    "<figure><img src=\"{}\" width=\"{}\" height=\"{}\" alt=\"{what} of {} from above\"><figcaption>{what}, from above</figcaption></figure>",
                    escape(src),
                    p.size_bev.0,
                    p.size_bev.1,
                    escape(&m.token)
                );
            }
            s.push_str("</div></article>");
        }
    }
    if drawn == 0 {
        s.push_str("<p>No sample drawn.</p>");
    }
    // The full table, ranked.
    let mut order: Vec<usize> = rk.best.clone();
    let mut rest: Vec<usize> = (0..page.per_sample.len())
        .filter(|i| !rk.best.contains(i) && !rk.worst.contains(i) && !rk.unranked.contains(i))
        .collect();
    rest.sort_by(|&a, &b| {
        let (ma, mb) = (&page.per_sample[a], &page.per_sample[b]);
        mb.m_f
            .partial_cmp(&ma.m_f)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then_with(|| ma.token.cmp(&mb.token))
    });
    order.extend(rest);
    order.extend(rk.worst.iter().rev());
    order.extend(&rk.unranked);
    let rows: Vec<Row> = order
        .iter()
        .enumerate()
        .map(|(rank, &i)| {
            let m = &page.per_sample[i];
            Row {
                label: format!("{} {}", rank + 1, m.token),
                cells: vec![
                    opt_pct(m.m_f),
                    opt_pct(m.m_precision),
                    opt_pct(m.m_recall),
                    opt_pct(m.detection),
                    opt_pct(m.c_iou),
                    opt_pct(m.c_iou_strict),
                    opt_pct(m.object_iou),
                    format!("{} / {}", m.gt_lanes, m.pred_lanes),
                    format!("{} / {}", m.gt_objects, m.pred_objects),
                ],
                class: "",
            }
        })
        .collect();
    let _ = writeln!(
        s,
        "<details id=\"all-samples\"><summary>All {} samples, ranked by M-F</summary>{}</details></section>",
        page.per_sample.len(),
        table(
            "samples-table",
            "Per-sample metrics (values in %; – where the protocol does not score the sample)",
            &[
                "rank, token",
                "M-F",
                "M-Pre",
                "M-Rec",
                "Detect",
                "C-IoU",
                "C-IoU strict",
                "object IoU",
                "lanes GT / pred",
                "objects GT / pred"
            ],
            &rows,
        )
    );
}

#[cfg(test)]
mod tests;
