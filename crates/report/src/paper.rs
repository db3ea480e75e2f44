//! The paper's published numbers (`configs/eval/paper-numbers.toml`, compiled in).

use std::collections::BTreeMap;

use serde::Deserialize;

const PAPER_NUMBERS: &str = include_str!("../../../configs/eval/paper-numbers.toml");

/// A paper-numbers file that does not parse.
#[derive(Debug, thiserror::Error)]
#[error("{origin}: {message}")]
pub struct PaperError {
    /// Where the text came from.
    pub origin: String,
    /// What is wrong (TOML's message names the line and the key).
    pub message: String,
}

/// The published numbers a report compares against, in % as printed.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperNumbers {
    /// Version of the file.
    pub version: u32,
    /// The publication.
    pub source: String,
    /// The dataset the numbers were measured on.
    pub dataset: String,
    /// Lane-graph rows.
    #[serde(default)]
    pub lanes: Vec<PaperLanes>,
    /// Object IoU rows.
    #[serde(default)]
    pub objects: Vec<PaperObjects>,
}

/// One published row of lane-graph metrics (absent where the table has none).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperLanes {
    /// The table, e.g. `Table 1`.
    pub table: String,
    /// The method as the table names it.
    pub method: String,
    /// M-Pre (%).
    pub m_precision: Option<f64>,
    /// M-Rec (%).
    pub m_recall: Option<f64>,
    /// Detection ratio (%).
    pub detection: Option<f64>,
    /// C-Pre (%).
    pub c_precision: Option<f64>,
    /// C-Rec (%).
    pub c_recall: Option<f64>,
    /// C-IoU (%).
    pub c_iou: Option<f64>,
}

/// One published row of object IoU per class.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperObjects {
    /// The table.
    pub table: String,
    /// The method.
    pub method: String,
    /// The mean over the table's classes (%).
    pub mean: f64,
    /// IoU per class name (%).
    pub iou: BTreeMap<String, f64>,
}

impl PaperNumbers {
    /// The numbers of Can et al., ICCV 2021, from the repository's versioned file.
    pub fn stsu_iccv2021() -> PaperNumbers {
        // The compiled-in file is tested below; a broken edit fails the build's tests.
        PaperNumbers::parse(PAPER_NUMBERS, "configs/eval/paper-numbers.toml")
            .unwrap_or_else(|e| unreachable!("{e}"))
    }

    /// Parses a paper-numbers TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<PaperNumbers, PaperError> {
        toml::from_str(text).map_err(|e| PaperError {
            origin: origin.to_string(),
            message: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compiled_in_numbers_are_the_papers() {
        let p = PaperNumbers::stsu_iccv2021();
        assert_eq!(p.dataset, "nuScenes val");
        let ours = p
            .lanes
            .iter()
            .find(|l| l.method.starts_with("Ours"))
            .expect("Table 1 Ours");
        // docs/protocol.md §5: M-Pre 60.7, M-Rec 54.7, Detect 60.6, C-Pre 60.5, C-Rec 52.2,
        // C-IoU 38.9.
        assert_eq!(
            [
                ours.m_precision,
                ours.m_recall,
                ours.detection,
                ours.c_precision,
                ours.c_recall,
                ours.c_iou
            ],
            [60.7, 54.7, 60.6, 60.5, 52.2, 38.9].map(Some)
        );
        let refined = p
            .objects
            .iter()
            .find(|o| o.table == "Table 3")
            .expect("Table 3");
        assert_eq!(refined.mean, 14.9);
        assert_eq!(refined.iou.get("car"), Some(&32.5));
        assert_eq!(refined.iou.len(), 6);
        for o in &p.objects {
            // Each row's mean is the printed mean of its six classes (to the rounding).
            let mean = o.iou.values().sum::<f64>() / o.iou.len() as f64;
            assert!((mean - o.mean).abs() < 0.1, "{}: {mean}", o.method);
        }
    }

    #[test]
    fn unknown_keys_are_errors_with_the_line() {
        let text = "version = 1\nsource = \"x\"\ndataset = \"y\"\n[[lanes]]\ntable = \"T\"\nmethod = \"m\"\nm_prec = 1.0\n";
        let e = PaperNumbers::parse(text, "bad.toml").expect_err("unknown key");
        let msg = e.to_string();
        assert!(msg.starts_with("bad.toml: "), "{msg}");
        assert!(msg.contains("m_prec") && msg.contains("line 7"), "{msg}");
    }
}
