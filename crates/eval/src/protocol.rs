//! Evaluation protocols: versioned data files under `configs/eval/`, resolved once into a
//! validated [`Protocol`].
//!
//! The built-in protocols are compiled into the library (so `bevgraph eval` works from any
//! directory); a user may also pass the path of their own TOML file of the same shape.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Names of the protocols that ship with bevgraph.
pub const BUILTIN: &[&str] = &["stsu-v1", "openlane-v2"];

const STSU_V1: &str = include_str!("../../../configs/eval/stsu-v1.toml");
const OPENLANE_V2: &str = include_str!("../../../configs/eval/openlane-v2.toml");

/// Why a protocol could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The file could not be read.
    #[error("{path}: cannot read the protocol file: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed or has a field of the wrong type or name.
    #[error("{path}: {message}")]
    Parse {
        /// The file (or `builtin:NAME`).
        path: String,
        /// What toml said, with line and column.
        message: String,
    },
    /// A value is out of its range.
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file (or `builtin:NAME`).
        path: String,
        /// The offending field, e.g. `lanes.thresholds`.
        field: String,
        /// What was expected.
        message: String,
    },
    /// Neither a built-in name nor an existing file.
    #[error(
        "unknown protocol {0:?}: expected one of {BUILTIN:?} or the path of a protocol TOML file"
    )]
    Unknown(String),
}

/// A resolved, validated evaluation protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// Name and version, e.g. `stsu-v1`.
    pub name: String,
    /// Which metric family the protocol computes.
    pub family: Family,
    /// One line for humans.
    #[serde(default)]
    pub description: String,
    /// Lane-graph settings (both families read the score threshold).
    pub lanes: LaneProtocol,
    /// Object settings (family `stsu`).
    #[serde(default)]
    pub objects: Option<ObjectProtocol>,
    /// OpenLane-V2 settings (family `openlane`).
    #[serde(default)]
    pub openlane: Option<crate::openlane::OpenLaneConfig>,
}

/// The metric family of a protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// The STSU reference metrics (docs/protocol.md §5).
    Stsu,
    /// The OpenLane-V2 lane metrics DET_l and TOP_ll.
    Openlane,
}

/// How each estimate picks its ground-truth lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Matching {
    /// Mean over control points of the squared Euclidean distance (the reference code).
    MeanSquared,
    /// Mean absolute difference of the coefficients (the paper text).
    L1,
}

/// What to do with samples that have no ground-truth centerline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EmptyGt {
    /// Leave the whole sample out (the reference code), and report how many.
    Skip,
    /// Score it: every estimate and every predicted edge is a false positive.
    Count,
}

/// Where the reference code books the surplus estimates of a class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SurplusEstimates {
    /// As the reference code: at the last IoU threshold only.
    LastThreshold,
    /// At every IoU threshold.
    AllThresholds,
}

/// Lane-graph settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaneProtocol {
    /// A predicted centerline takes part when `score > score_threshold`.
    pub score_threshold: f64,
    /// A predicted edge exists when `association > association_threshold`.
    #[serde(default = "default_assoc")]
    pub association_threshold: f64,
    /// Points sampled per curve.
    #[serde(default = "default_samples")]
    pub samples_per_curve: usize,
    /// Point distance thresholds in normalised units, strictly increasing.
    #[serde(default)]
    pub thresholds: Vec<f64>,
    /// Estimate-to-GT matching.
    #[serde(default = "default_matching")]
    pub matching: Matching,
    /// Samples without GT centerlines.
    #[serde(default = "default_empty_gt")]
    pub samples_without_gt: EmptyGt,
    /// Added to precision / recall / IoU denominators.
    #[serde(default = "default_eps")]
    pub epsilon: f64,
    /// Added to F-score and detection-ratio denominators.
    #[serde(default = "default_f_eps")]
    pub f_epsilon: f64,
}

/// Object settings (family `stsu`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectProtocol {
    /// A predicted object takes part when `score >= score_threshold`.
    pub score_threshold: f64,
    /// Scored classes, in report order.
    pub classes: Vec<String>,
    /// Classes accepted in files but not scored.
    #[serde(default)]
    pub ignored_classes: Vec<String>,
    /// Instance matching thresholds on mask IoU (TP when IoU >= t).
    pub iou_thresholds: Vec<f64>,
    /// Added to the IoU denominators.
    #[serde(default = "default_eps")]
    pub epsilon: f64,
    /// Added to the instance precision / recall denominators.
    #[serde(default = "default_f_eps")]
    pub instance_epsilon: f64,
    /// Where surplus estimates are counted.
    #[serde(default = "default_surplus")]
    pub surplus_estimates: SurplusEstimates,
    /// Per-class thresholds for a refined semantic map.
    #[serde(default)]
    pub refine_thresholds: std::collections::BTreeMap<String, f64>,
}

fn default_assoc() -> f64 {
    0.4
}
fn default_samples() -> usize {
    100
}
fn default_matching() -> Matching {
    Matching::MeanSquared
}
fn default_empty_gt() -> EmptyGt {
    EmptyGt::Skip
}
fn default_eps() -> f64 {
    1e-4
}
fn default_f_eps() -> f64 {
    1e-3
}
fn default_surplus() -> SurplusEstimates {
    SurplusEstimates::LastThreshold
}

impl Protocol {
    /// A built-in protocol by name (`stsu-v1`, `openlane-v2`).
    pub fn builtin(name: &str) -> Result<Protocol, ProtocolError> {
        let text = match name {
            "stsu-v1" => STSU_V1,
            "openlane-v2" => OPENLANE_V2,
            _ => return Err(ProtocolError::Unknown(name.to_string())),
        };
        Protocol::parse(text, &format!("builtin:{name}"))
    }

    /// The default protocol, `stsu-v1`.
    pub fn stsu_v1() -> Protocol {
        // The built-in file is tested to parse and validate.
        Protocol::builtin("stsu-v1").unwrap_or_else(|e| unreachable!("built-in stsu-v1: {e}"))
    }

    /// A built-in name, or else the path of a protocol TOML file.
    pub fn resolve(name_or_path: &str) -> Result<Protocol, ProtocolError> {
        if BUILTIN.contains(&name_or_path) {
            return Protocol::builtin(name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.exists() {
            return Protocol::load(path);
        }
        Err(ProtocolError::Unknown(name_or_path.to_string()))
    }

    /// Reads a protocol TOML file.
    pub fn load(path: &Path) -> Result<Protocol, ProtocolError> {
        let text = std::fs::read_to_string(path).map_err(|source| ProtocolError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Protocol::parse(&text, &path.display().to_string())
    }

    /// Parses and validates protocol TOML; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Protocol, ProtocolError> {
        let p: Protocol = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        p.validate(origin)?;
        Ok(p)
    }

    fn validate(&self, origin: &str) -> Result<(), ProtocolError> {
        let bad = |field: &str, message: String| ProtocolError::Invalid {
            path: origin.to_string(),
            field: field.to_string(),
            message,
        };
        let l = &self.lanes;
        if !(l.score_threshold.is_finite() && (0.0..1.0).contains(&l.score_threshold)) {
            return Err(bad(
                "lanes.score_threshold",
                format!("expected a number in [0, 1), found {}", l.score_threshold),
            ));
        }
        if !(l.association_threshold.is_finite() && (0.0..1.0).contains(&l.association_threshold)) {
            return Err(bad(
                "lanes.association_threshold",
                format!(
                    "expected a number in [0, 1), found {}",
                    l.association_threshold
                ),
            ));
        }
        if l.samples_per_curve < 2 {
            return Err(bad(
                "lanes.samples_per_curve",
                format!("expected at least 2, found {}", l.samples_per_curve),
            ));
        }
        for (name, eps) in [
            ("lanes.epsilon", l.epsilon),
            ("lanes.f_epsilon", l.f_epsilon),
        ] {
            if !(eps.is_finite() && eps >= 0.0) {
                return Err(bad(
                    name,
                    format!("expected a finite number >= 0, found {eps}"),
                ));
            }
        }
        match self.family {
            Family::Stsu => {
                increasing_positive(&l.thresholds).map_err(|m| bad("lanes.thresholds", m))?;
                let Some(o) = &self.objects else {
                    return Err(bad(
                        "objects",
                        "the stsu family needs an [objects] section".into(),
                    ));
                };
                if !(o.score_threshold.is_finite() && (0.0..=1.0).contains(&o.score_threshold)) {
                    return Err(bad(
                        "objects.score_threshold",
                        format!("expected a number in [0, 1], found {}", o.score_threshold),
                    ));
                }
                if o.classes.is_empty() {
                    return Err(bad("objects.classes", "expected at least one class".into()));
                }
                let mut seen = std::collections::BTreeSet::new();
                for c in o.classes.iter().chain(&o.ignored_classes) {
                    if c.is_empty() || !seen.insert(c.as_str()) {
                        return Err(bad(
                            "objects.classes",
                            format!("class names must be unique and non-empty: {c:?}"),
                        ));
                    }
                }
                increasing_positive(&o.iou_thresholds)
                    .map_err(|m| bad("objects.iou_thresholds", m))?;
                if o.iou_thresholds.iter().any(|&t| t > 1.0) {
                    return Err(bad(
                        "objects.iou_thresholds",
                        "expected IoU thresholds in (0, 1]".into(),
                    ));
                }
                for (name, eps) in [
                    ("objects.epsilon", o.epsilon),
                    ("objects.instance_epsilon", o.instance_epsilon),
                ] {
                    if !(eps.is_finite() && eps >= 0.0) {
                        return Err(bad(
                            name,
                            format!("expected a finite number >= 0, found {eps}"),
                        ));
                    }
                }
            }
            Family::Openlane => {
                let Some(ol) = &self.openlane else {
                    return Err(bad(
                        "openlane",
                        "the openlane family needs an [openlane] section".into(),
                    ));
                };
                increasing_positive(&ol.frechet_thresholds)
                    .map_err(|m| bad("openlane.frechet_thresholds", m))?;
                if ol.points_per_lane < 2 {
                    return Err(bad(
                        "openlane.points_per_lane",
                        format!("expected at least 2, found {}", ol.points_per_lane),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The class list scene files are read with under this protocol: its scored and
    /// ignored classes, or the reference code's eight when it names none.
    ///
    /// # Errors
    /// The protocol's class names do not make a class list (empty, padded or repeated).
    pub fn class_list(&self) -> Result<scene::ClassList, scene::ClassListError> {
        let known = self.known_classes();
        if known.is_empty() {
            Ok(scene::ClassList::nuscenes_reference())
        } else {
            scene::ClassList::new(known)
        }
    }

    /// Every class name that may appear in files evaluated with this protocol.
    pub fn known_classes(&self) -> Vec<String> {
        match &self.objects {
            Some(o) => o
                .classes
                .iter()
                .chain(&o.ignored_classes)
                .cloned()
                .collect(),
            None => Vec::new(),
        }
    }
}

fn increasing_positive(v: &[f64]) -> Result<(), String> {
    if v.is_empty() {
        return Err("expected at least one threshold".into());
    }
    if v.iter().any(|t| !t.is_finite() || *t <= 0.0) {
        return Err(format!("expected finite positive thresholds, found {v:?}"));
    }
    if v.windows(2).any(|w| w[0] >= w[1]) {
        return Err(format!(
            "expected strictly increasing thresholds, found {v:?}"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse_and_validate() {
        for name in BUILTIN {
            let p = Protocol::builtin(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(&p.name, name);
        }
        let p = Protocol::stsu_v1();
        assert_eq!(p.lanes.thresholds.len(), 10);
        // The thresholds are the literals of the reference code.
        let reference = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1];
        assert_eq!(p.lanes.thresholds, reference);
        assert_eq!(p.lanes.score_threshold, 0.3);
        assert_eq!(p.lanes.association_threshold, 0.4);
        assert_eq!(p.objects.as_ref().map(|o| o.classes.len()), Some(6));
    }

    #[test]
    fn unknown_fields_and_bad_values_name_the_field() {
        let text = STSU_V1.replace("matching = \"mean-squared\"", "matchng = \"l1\"");
        let e = Protocol::parse(&text, "my.toml").expect_err("typo");
        assert!(
            e.to_string().contains("my.toml") && e.to_string().contains("matchng"),
            "{e}"
        );

        let text = STSU_V1.replace("0.09, 0.1]", "0.1, 0.09]");
        let e = Protocol::parse(&text, "my.toml").expect_err("order");
        assert!(e.to_string().contains("lanes.thresholds"), "{e}");

        let text = STSU_V1.replace(
            "score_threshold = 0.3\n# Scored",
            "score_threshold = 1.5\n# Scored",
        );
        let e = Protocol::parse(&text, "my.toml").expect_err("range");
        assert!(e.to_string().contains("objects.score_threshold"), "{e}");
    }

    #[test]
    fn unknown_names_are_rejected() {
        let e = Protocol::resolve("stsu-v9").expect_err("unknown");
        assert!(e.to_string().contains("stsu-v1"), "{e}");
    }
}
