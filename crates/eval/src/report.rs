//! The evaluation report: the JSON of `bevgraph eval --json` and the table it prints.

use std::fmt::{self, Write as _};

use serde::Serialize;
use serde::ser::{SerializeMap, Serializer};

use crate::lanes::{ConnectivityMetrics, LaneMetrics};
use crate::objects::ObjectMetrics;
use crate::openlane::OpenLaneReport;

/// Everything one evaluation produced. Fractions in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// Protocol name and version.
    pub protocol: String,
    /// Samples scored.
    pub samples: u64,
    /// Samples left out because they have no GT centerline (protocol `samples_without_gt`).
    pub skipped_no_gt: u64,
    /// GT samples without a prediction, counted as empty (only with `allow_missing`).
    pub missing_predictions: u64,
    /// Point precision / recall and detection (family `stsu`).
    pub lanes: Option<LaneMetrics>,
    /// Connectivity (family `stsu`).
    pub connectivity: Option<ConnectivityMetrics>,
    /// Objects (family `stsu`).
    pub objects: Option<ObjectMetrics>,
    /// DET_l and TOP_ll (family `openlane`).
    pub openlane: Option<OpenLaneReport>,
}

impl Serialize for Report {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("protocol", &self.protocol)?;
        m.serialize_entry("samples", &self.samples)?;
        m.serialize_entry("skipped_no_gt", &self.skipped_no_gt)?;
        if self.missing_predictions > 0 {
            m.serialize_entry("missing_predictions", &self.missing_predictions)?;
        }
        if let Some(l) = &self.lanes {
            m.serialize_entry("lanes", l)?;
        }
        if let Some(c) = &self.connectivity {
            m.serialize_entry("connectivity", c)?;
        }
        if let Some(o) = &self.objects {
            m.serialize_entry("objects", &ObjectsJson(o))?;
        }
        if let Some(o) = &self.openlane {
            m.serialize_entry("openlane", o)?;
        }
        m.end()
    }
}

/// `{"iou": {CLASS: ..}, "miou", "instance": {..}, "cells": {..}}` with classes in protocol
/// order, and `"refined": {"iou", "miou", "thresholds", "samples_with_map", "cells"}` when
/// the predictions carry semantic maps.
struct ObjectsJson<'a>(&'a ObjectMetrics);

struct PerClass<'a, T>(&'a [String], &'a [T]);

impl<T: Serialize> Serialize for PerClass<'_, T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (name, v) in self.0.iter().zip(self.1) {
            m.serialize_entry(name, v)?;
        }
        m.end()
    }
}

impl Serialize for ObjectsJson<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let o = self.0;
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("iou", &PerClass(&o.classes, &o.iou))?;
        m.serialize_entry("miou", &o.miou)?;
        m.serialize_entry("instance", &o.instance)?;
        #[derive(Serialize)]
        struct Cells<'a> {
            tp: PerClass<'a, u64>,
            fp: PerClass<'a, u64>,
            #[serde(rename = "fn")]
            fn_: PerClass<'a, u64>,
        }
        let cells = Cells {
            tp: PerClass(&o.classes, &o.seg_tp),
            fp: PerClass(&o.classes, &o.seg_fp),
            fn_: PerClass(&o.classes, &o.seg_fn),
        };
        m.serialize_entry("cells", &cells)?;
        if let Some(r) = &o.refined {
            #[derive(Serialize)]
            struct Refined<'a> {
                iou: PerClass<'a, f64>,
                miou: f64,
                thresholds: PerClass<'a, f64>,
                samples_with_map: u64,
                cells: Cells<'a>,
                mean_probability: MeanProbability<'a>,
            }
            #[derive(Serialize)]
            struct MeanProbability<'a> {
                gt: PerClass<'a, f64>,
                other: PerClass<'a, f64>,
            }
            let refined = Refined {
                iou: PerClass(&r.classes, &r.iou),
                miou: r.miou,
                thresholds: PerClass(&r.classes, &r.thresholds),
                samples_with_map: r.samples_with_map,
                cells: Cells {
                    tp: PerClass(&r.classes, &r.cells.tp),
                    fp: PerClass(&r.classes, &r.cells.fp),
                    fn_: PerClass(&r.classes, &r.cells.fn_),
                },
                mean_probability: MeanProbability {
                    gt: PerClass(&r.classes, &r.mean_probability_gt),
                    other: PerClass(&r.classes, &r.mean_probability_other),
                },
            };
            m.serialize_entry("refined", &refined)?;
        }
        m.end()
    }
}

impl Report {
    /// The report as pretty JSON.
    pub fn to_json_pretty(&self) -> String {
        // Serialising plain numbers and strings cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_else(|e| unreachable!("report JSON: {e}"))
    }
}

fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut out = String::new();
        let _ = write!(
            out,
            "protocol {}: {} samples scored",
            self.protocol, self.samples
        );
        if self.skipped_no_gt > 0 {
            let _ = write!(out, ", {} skipped (no GT centerline)", self.skipped_no_gt);
        }
        if self.missing_predictions > 0 {
            let _ = write!(
                out,
                ", {} without prediction (counted as empty)",
                self.missing_predictions
            );
        }
        out.push_str("\nvalues in %, as the paper's tables\n");
        if let Some(l) = &self.lanes {
            out.push_str("\nlanes         M-Pre   M-Rec     M-F  Detect\n");
            let _ = writeln!(
                out,
                "            {:>7} {:>7} {:>7} {:>7}",
                pct(l.m_precision),
                pct(l.m_recall),
                pct(l.m_f),
                pct(l.detection)
            );
            out.push_str("\nthreshold  ");
            for t in &l.thresholds {
                let _ = write!(out, "{:>6}", format!("{t}"));
            }
            out.push_str("\nprecision  ");
            for v in &l.precision {
                let _ = write!(out, "{:>6}", format!("{:.1}", 100.0 * v));
            }
            out.push_str("\nrecall     ");
            for v in &l.recall {
                let _ = write!(out, "{:>6}", format!("{:.1}", 100.0 * v));
            }
            out.push('\n');
        }
        if let Some(c) = &self.connectivity {
            out.push_str(
                "\nconnectivity  C-Pre   C-Rec   C-IoU     C-F       TP       FP       FN\n",
            );
            let row = |out: &mut String, name: &str, c: &ConnectivityMetrics| {
                let _ = writeln!(
                    out,
                    "{:<10}  {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8}",
                    name,
                    pct(c.precision),
                    pct(c.recall),
                    pct(c.iou),
                    pct(c.f),
                    c.tp,
                    c.fp,
                    c.fn_
                );
            };
            row(&mut out, &self.protocol, c);
            if let Some(s) = &c.strict {
                row(&mut out, "strict", s);
            }
            if let Some(b) = &c.tp_breakdown {
                let _ = writeln!(
                    out,
                    "TPs: {} true GT edges, {} self-pairs, {} pairs matched to the same GT lane (strict counts only GT edges)",
                    b.edges, b.self_pairs, b.same_lane
                );
            }
        }
        if let Some(o) = &self.objects {
            out.push_str("\nobject IoU  ");
            for c in &o.classes {
                let _ = write!(out, "{:>11}", short(c));
            }
            out.push_str("       mean\n            ");
            for v in &o.iou {
                let _ = write!(out, "{:>11}", pct(*v));
            }
            let _ = writeln!(out, "{:>11}", pct(o.miou));
            if let Some(r) = &o.refined {
                // The raw boxes' row above; the refined map's below, labelled.
                out.push_str("refined     ");
                for v in &r.iou {
                    let _ = write!(out, "{:>11}", pct(*v));
                }
                let _ = writeln!(out, "{:>11}", pct(r.miou));
                for (name, v) in [
                    ("mean p GT", &r.mean_probability_gt),
                    ("mean p else", &r.mean_probability_other),
                ] {
                    let _ = write!(out, "{name:<12}");
                    for p in v {
                        let _ = write!(out, "{:>11}", pct(*p));
                    }
                    out.push('\n');
                }
                let _ = writeln!(
                    out,
                    "(first row: raw boxes; refined: the semantic map at per-class thresholds, {} samples with a map;\n mean p: the map's mean probability of the class on its GT cells and on the other visible cells)",
                    r.samples_with_map
                );
            }
            let i = &o.instance;
            out.push_str("\ninstances (pooled over classes; per class in the JSON)\n            ");
            for t in &i.thresholds {
                let _ = write!(out, "{:>11}", format!("IoU>={t}"));
            }
            out.push_str("\nprecision   ");
            for v in &i.precision {
                let _ = write!(out, "{:>11}", pct(*v));
            }
            out.push_str("\nrecall      ");
            for v in &i.recall {
                let _ = write!(out, "{:>11}", pct(*v));
            }
            out.push('\n');
            for band in &i.by_depth {
                let _ = write!(
                    out,
                    "{:<12}",
                    format!("  {:.0}-{:.0} m", band.z_min, band.z_max)
                );
                for v in &band.recall {
                    let _ = write!(out, "{:>11}", pct(*v));
                }
                let _ = writeln!(out, "   ({} GT)", band.gt_objects);
            }
        }
        if let Some(ol) = &self.openlane {
            out.push_str("\nOpenLane-V2   DET_l  TOP_ll\n");
            let _ = writeln!(
                out,
                "            {:>7} {:>7}",
                pct(ol.det_l),
                pct(ol.top_ll)
            );
            out.push_str("DET_l per Frechet threshold: ");
            let parts: Vec<String> = ol.det_l_per_threshold.iter().map(|v| pct(*v)).collect();
            let _ = writeln!(out, "{}", parts.join(" / "));
        }
        f.write_str(&out)
    }
}

fn short(class: &str) -> &str {
    match class {
        "pedestrian" => "ped",
        "motorcycle" => "motor",
        "bicycle" => "bike",
        "construction_vehicle" => "constr",
        other => other,
    }
}
