//! Pins bevgraph's stsu-v1 numbers to those of the STSU reference code, bit for bit.
//!
//! The fixture `fixtures/reference_seed2024_n150.json` is the output of our harness
//! `scripts/stsu_reference_metrics.py`, which runs the reference code (github.com/ybarancan/STSU,
//! imported at run time from a checkout; none of it is in this repository) on the 150 scene
//! pairs that `eval::bench::generate_pairs(2024, 150, &PairSettings::default())` produces. Only
//! the resulting numbers are committed, not the pairs. It was made, from the repository root,
//! with:
//!
//! ```sh
//! cargo build --release -p bevgraph
//! target/release/bevgraph bench eval --samples 150 --seed 2024 --write-pairs /tmp/ref2024
//! /work/venv-peer/bin/python scripts/stsu_reference_metrics.py --stsu-repo /tmp/stsu \
//!     --gt /tmp/ref2024/gt.jsonl --pred /tmp/ref2024/pred.jsonl \
//!     --json crates/eval/tests/fixtures/reference_seed2024_n150.json
//! ```
//!
//! (`/tmp/stsu`: a clone of the reference repository; `/work/venv-peer`: Python 3.11 with
//! numpy 2.4.6, scipy 1.17.1, opencv-python-headless 5.1.0.95, as `scripts/bench-eval.sh`
//! installs them.)
//!
//! The test regenerates the same pairs in memory, so the generator in `eval::bench` (and
//! `PairSettings::default()`) must not change without regenerating the fixture with the
//! commands above.

use eval::bench::{PairSettings, generate_pairs};
use eval::{EvalOptions, Protocol, Report};
use serde_json::Value;

const SEED: u64 = 2024;
const SAMPLES: usize = 150;
const FIXTURE: &str = include_str!("fixtures/reference_seed2024_n150.json");

fn report(threads: usize) -> Report {
    let (gt, pred) = generate_pairs(SEED, SAMPLES, &PairSettings::default());
    let opts = EvalOptions {
        threads,
        ..EvalOptions::default()
    };
    eval::evaluate(&gt, &pred, &[], &Protocol::stsu_v1(), &opts).expect("evaluation")
}

/// Collects the comparisons, so that one run names every differing value.
struct Check<'a> {
    fixture: &'a Value,
    compared: usize,
    failures: Vec<String>,
}

impl<'a> Check<'a> {
    /// The fixture value at a dotted path (`lanes.precision`, `objects.iou.car`); a last
    /// part with a threshold keeps its dot (`objects.instance.recall@0.25`).
    fn get(&mut self, key: &str) -> Option<&'a Value> {
        let (path, threshold) = key.split_once('@').unwrap_or((key, ""));
        let mut parts: Vec<String> = path.split('.').map(str::to_string).collect();
        if !threshold.is_empty()
            && let Some(last) = parts.last_mut()
        {
            *last = format!("{last}@{threshold}");
        }
        let mut v = self.fixture;
        for part in &parts {
            match v.get(part) {
                Some(next) => v = next,
                None => {
                    self.failures.push(format!("{key}: not in the fixture"));
                    return None;
                }
            }
        }
        Some(v)
    }

    fn float_value(&mut self, key: &str, ours: f64, reference: &Value) {
        self.compared += 1;
        match reference.as_f64() {
            Some(r) if r.to_bits() == ours.to_bits() => {}
            Some(r) => self.failures.push(format!(
                "{key}: ours {ours:?} (bits {:#018x}), reference {r:?} (bits {:#018x})",
                ours.to_bits(),
                r.to_bits()
            )),
            None => self.failures.push(format!(
                "{key}: ours {ours:?}, reference {reference} (not a number)"
            )),
        }
    }

    fn count_value(&mut self, key: &str, ours: u64, reference: &Value) {
        self.compared += 1;
        if reference.as_u64() != Some(ours) {
            self.failures
                .push(format!("{key}: ours {ours}, reference {reference}"));
        }
    }

    fn float(&mut self, key: &str, ours: f64) {
        if let Some(r) = self.get(key) {
            self.float_value(key, ours, r);
        }
    }

    fn count(&mut self, key: &str, ours: u64) {
        if let Some(r) = self.get(key) {
            self.count_value(key, ours, r);
        }
    }

    fn array<T: Copy>(
        &mut self,
        key: &str,
        ours: &[T],
        mut each: impl FnMut(&mut Self, &str, T, &Value),
    ) {
        let Some(r) = self.get(key) else { return };
        let Some(r) = r.as_array() else {
            self.failures
                .push(format!("{key}: not an array in the fixture"));
            return;
        };
        if r.len() != ours.len() {
            self.failures.push(format!(
                "{key}: ours has {} values, the reference {}",
                ours.len(),
                r.len()
            ));
            return;
        }
        for (i, (&o, rv)) in ours.iter().zip(r).enumerate() {
            each(self, &format!("{key}[{i}]"), o, rv);
        }
    }

    fn floats(&mut self, key: &str, ours: &[f64]) {
        self.array(key, ours, Self::float_value);
    }

    fn counts(&mut self, key: &str, ours: &[u64]) {
        self.array(key, ours, Self::count_value);
    }
}

#[test]
fn stsu_v1_numbers_are_bit_identical_to_the_reference_code() {
    let fixture: Value = serde_json::from_str(FIXTURE).expect("fixture JSON");
    let r = report(1);
    let mut c = Check {
        fixture: &fixture,
        compared: 0,
        failures: Vec::new(),
    };

    // The harness reads 150 GT samples and evaluates those with a GT centerline; no other
    // sample may have been skipped, no object update may have raised.
    c.count("samples", SAMPLES as u64);
    c.count("evaluated", r.samples);
    c.count("skipped_no_gt", r.skipped_no_gt);
    c.count("skipped_other", 0);
    c.count("objects.update_exceptions", 0);
    assert_eq!(r.missing_predictions, 0);

    let l = r.lanes.as_ref().expect("lane metrics");
    c.float("lanes.m_precision", l.m_precision);
    c.float("lanes.m_recall", l.m_recall);
    c.float("lanes.m_f", l.m_f);
    c.float("lanes.detection", l.detection);
    c.floats("lanes.thresholds", &l.thresholds);
    c.floats("lanes.precision", &l.precision);
    c.floats("lanes.recall", &l.recall);
    c.counts("lanes.tp", &l.tp);
    c.counts("lanes.fp", &l.fp);
    c.counts("lanes.fn", &l.fn_);
    c.count("lanes.matched_gt", l.matched_gt);
    c.count("lanes.unmatched_gt", l.unmatched_gt);

    let k = r.connectivity.as_ref().expect("connectivity");
    c.float("connectivity.precision", k.precision);
    c.float("connectivity.recall", k.recall);
    c.float("connectivity.iou", k.iou);
    c.float("connectivity.f", k.f);
    c.count("connectivity.tp", k.tp);
    c.count("connectivity.fp", k.fp);
    c.count("connectivity.fn", k.fn_);

    let o = r.objects.as_ref().expect("object metrics");
    for (i, class) in o.classes.iter().enumerate() {
        c.float(&format!("objects.iou.{class}"), o.iou[i]);
        c.count(&format!("objects.seg_counts.{class}.tp"), o.seg_tp[i]);
        c.count(&format!("objects.seg_counts.{class}.fp"), o.seg_fp[i]);
        c.count(&format!("objects.seg_counts.{class}.fn"), o.seg_fn[i]);
    }
    c.float("objects.miou", o.miou);

    // The reference reports instance counts per class only; the harness's pooled precision
    // and recall apply the reference's formula to the counts summed over the classes.
    let inst = &o.instance;
    assert_eq!(inst.per_class.len(), o.classes.len());
    for (t_i, t) in inst.thresholds.iter().enumerate() {
        c.float(
            &format!("objects.instance.precision@{t}"),
            inst.precision[t_i],
        );
        c.float(&format!("objects.instance.recall@{t}"), inst.recall[t_i]);
        let mut sums = [0u64; 3];
        for pc in &inst.per_class {
            let key = |what: &str| format!("objects.instance.per_class.{}.{what}@{t}", pc.class);
            c.float(&key("precision"), pc.precision[t_i]);
            c.float(&key("recall"), pc.recall[t_i]);
            c.count(&key("tp"), pc.tp[t_i]);
            c.count(&key("fp"), pc.fp[t_i]);
            c.count(&key("fn"), pc.fn_[t_i]);
            for (sum, what) in sums.iter_mut().zip(["tp", "fp", "fn"]) {
                if let Some(v) = fixture
                    .pointer(&format!(
                        "/objects/instance/per_class/{}/{what}@{t}",
                        pc.class
                    ))
                    .and_then(Value::as_u64)
                {
                    *sum += v;
                }
            }
        }
        for ((ours, what), sum) in [inst.tp[t_i], inst.fp[t_i], inst.fn_[t_i]]
            .into_iter()
            .zip(["tp", "fp", "fn"])
            .zip(sums)
        {
            c.compared += 1;
            if ours != sum {
                c.failures.push(format!(
                    "objects.instance.{what}@{t} (pooled): ours {ours}, reference per-class sum {sum}"
                ));
            }
        }
    }

    assert!(
        c.failures.is_empty(),
        "{} of {} values differ from the reference code's (fixture {}):\n{}",
        c.failures.len(),
        c.compared,
        "tests/fixtures/reference_seed2024_n150.json",
        c.failures.join("\n")
    );
    // Every value listed above, not a vacuous pass.
    assert!(c.compared > 200, "only {} values compared", c.compared);
}

#[test]
fn one_and_two_threads_give_the_same_report() {
    let one = report(1);
    let two = report(2);
    assert_eq!(one, two);
    assert_eq!(one.to_json_pretty(), two.to_json_pretty());
}
