//! `bevgraph eval`: score predicted scenes against ground truth.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use eval::protocol::{EmptyGt, Matching};
use eval::{EvalOptions, Protocol};
use geom::Mask;
use scene::{ClassList, ReadOptions, Scene, SceneKind};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph eval --gt examples/eval/gt.jsonl --pred examples/eval/pred.jsonl
  bevgraph eval --gt gt.jsonl --pred pred.jsonl --json metrics.json
  bevgraph eval --gt data/synth --split val --pred pred.jsonl
  bevgraph eval --gt gt.jsonl --pred pred.jsonl --protocol openlane-v2
  bevgraph eval --gt gt.jsonl --pred pred.jsonl --match l1 --empty-gt count
  bevgraph eval --gt data/synth-val --pred pred.jsonl --report report/

--report DIR writes DIR/index.html (open it in a browser; no network needed) and its
pictures in DIR/img/: the tables beside the paper's published numbers, the precision /
recall curves, and the best and worst samples by their own M-F (--report-samples) with
the camera image (from a dataset --gt) and the GT and predicted BEV side by side.";

/// Arguments of `bevgraph eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Ground truth: a scene file (JSON Lines, one scene per line, or JSON) or a dataset
    /// directory (with dataset.json and samples.jsonl; see --split).
    #[arg(long, value_name = "FILE|DIR")]
    pub gt: PathBuf,
    /// With a dataset directory as --gt: the split to evaluate (train, val, unassigned or
    /// all).
    #[arg(long, default_value = "val", value_parser = ["train", "val", "unassigned", "all"])]
    pub split: String,
    /// Predicted scenes, paired with the ground truth by `token`.
    #[arg(long, value_name = "FILE")]
    pub pred: PathBuf,
    /// Protocol: a built-in name (stsu-v1, openlane-v2) or the path of a protocol TOML file.
    #[arg(long, default_value = "stsu-v1", value_name = "NAME|FILE")]
    pub protocol: String,
    /// Also write the metrics as JSON (fractions in [0, 1]).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Count GT samples without a prediction as empty predictions instead of failing.
    #[arg(long)]
    pub allow_missing: bool,
    /// Estimate-to-GT matching: the reference code's mean squared distance, or the paper
    /// text's L1 on the coefficients. Overrides the protocol.
    #[arg(long = "match", value_enum, value_name = "RULE")]
    pub matching: Option<MatchArg>,
    /// Samples with no GT centerline: skip them (the reference code) or count every estimate
    /// as a false positive. Overrides the protocol.
    #[arg(long, value_enum, value_name = "MODE")]
    pub empty_gt: Option<EmptyGtArg>,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print nothing but errors (with --json).
    #[arg(long, short)]
    pub quiet: bool,
    /// Also write an HTML report into DIR (DIR/index.html and DIR/img/).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// With --report: how many samples to draw (the best half and the worst half by M-F).
    #[arg(long, value_name = "N", default_value_t = crate::report::DEFAULT_REPORT_SAMPLES, requires = "report")]
    pub report_samples: usize,
}

/// `--match`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MatchArg {
    /// Mean over control points of the squared distance (reference code, default).
    MeanSquared,
    /// Mean absolute coefficient difference (paper text).
    L1,
}

/// `--empty-gt`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum EmptyGtArg {
    /// Leave the sample out (reference code, default).
    Skip,
    /// Every estimate is a false positive.
    Count,
}

/// Reads both files with the protocol's class list, loads visibility masks, evaluates.
pub fn run(args: &EvalArgs) -> Result<()> {
    let mut protocol = Protocol::resolve(&args.protocol)?;
    if let Some(m) = args.matching {
        protocol.lanes.matching = match m {
            MatchArg::MeanSquared => Matching::MeanSquared,
            MatchArg::L1 => Matching::L1,
        };
    }
    if let Some(e) = args.empty_gt {
        protocol.lanes.samples_without_gt = match e {
            EmptyGtArg::Skip => EmptyGt::Skip,
            EmptyGtArg::Count => EmptyGt::Count,
        };
    }
    let classes = classes_of(&protocol)?;
    let (gt, visibility) = if args.gt.is_dir() {
        read_dataset(&args.gt, &args.split)?
    } else {
        let gt = read(&args.gt, SceneKind::GroundTruth, &classes)?.scenes;
        let visibility = dataset::visibility_masks(&args.gt, &gt)?;
        (gt, visibility)
    };
    if gt.is_empty() {
        bail!("{}: no ground-truth scenes", args.gt.display());
    }
    let opts = EvalOptions {
        allow_missing: args.allow_missing,
        threads: args.threads,
    };
    // Without a report (which shows prediction scenes), stsu-v1 predictions are streamed:
    // the memory does not grow with the prediction file.
    if protocol.family == eval::Family::Stsu && args.report.is_none() {
        let report = stream(args, &gt, &visibility, &classes, &protocol, &opts)?;
        return print_and_save(args, &report);
    }
    let pred_read = read(&args.pred, SceneKind::Prediction, &classes)?;
    let pred = pred_read.scenes;
    // The refined semantic maps the predictions reference, relative to their file.
    let maps = eval::MapSource {
        predictions: &args.pred,
        lines: &pred_read.lines,
    };
    let report =
        match eval::evaluate_with_maps(&gt, &pred, &visibility, Some(maps), &protocol, &opts) {
            Ok(r) => r,
            // Name the prediction file's line, which the library does not know.
            Err(eval::EvalError::UnknownToken { token, index }) => bail!(
                "{}:{}: token: {token:?} is not in the ground truth {}",
                args.pred.display(),
                pred_read.lines.get(index).copied().unwrap_or(index + 1),
                args.gt.display()
            ),
            Err(e) => {
                let context = format!(
                    "evaluating {} against {}",
                    args.pred.display(),
                    args.gt.display()
                );
                return Err(e).context(context);
            }
        };
    print_and_save(args, &report)?;
    if let Some(dir) = &args.report {
        let dataset = if args.gt.is_dir() {
            Some(dataset::Dataset::open(&args.gt)?)
        } else {
            None
        };
        let (stsu, openlane) = match protocol.family {
            eval::Family::Stsu => (Some((&protocol, &report)), None),
            eval::Family::Openlane => (None, Some(&report)),
        };
        let inputs = crate::report::ReportInputs {
            title: format!("bevgraph eval: {}", args.pred.display()),
            about: vec![
                ("ground truth".into(), args.gt.display().to_string()),
                ("predictions".into(), args.pred.display().to_string()),
                ("protocol".into(), protocol.name.clone()),
            ],
            notes: Vec::new(),
            our_dataset: format!("{} ({} samples)", args.gt.display(), gt.len()),
            gt: &gt,
            visibility: &visibility,
            pred: &pred,
            dataset: dataset.as_ref(),
            stsu,
            openlane,
            opts: &opts,
            cap: args.report_samples,
        };
        let files = crate::report::write_with_maps(dir, &inputs, Some(&args.pred))?;
        if !args.quiet {
            crate::outln!("report written to {}", files.index.display());
        }
    }
    Ok(())
}

/// Prints the table (unless --quiet) and writes --json.
fn print_and_save(args: &EvalArgs, report: &eval::Report) -> Result<()> {
    if !args.quiet {
        crate::out!("{report}");
    }
    if let Some(out) = &args.json {
        let mut text = report.to_json_pretty();
        text.push('\n');
        scene::write_bytes_atomic(out, text.as_bytes())?;
        if !args.quiet {
            crate::outln!("\nmetrics written to {}", out.display());
        }
    }
    Ok(())
}

/// Predictions read per batch by [`stream`]: what is held in memory at once.
const STREAM_BATCH: usize = 512;

/// Evaluates the prediction file as a stream ([`eval::StreamingEval`] over
/// [`scene::stream_scenes`]): the report `evaluate_with_maps` gives, with bounded memory.
fn stream(
    args: &EvalArgs,
    gt: &[Scene],
    visibility: &[Option<Mask>],
    classes: &ClassList,
    protocol: &Protocol,
    opts: &EvalOptions,
) -> Result<eval::Report> {
    let mut evaluation =
        eval::StreamingEval::new(gt, visibility, Some(&args.pred), protocol, opts)?;
    let opts_read = ReadOptions {
        kind: SceneKind::Prediction,
        classes,
    };
    let context = || {
        format!(
            "evaluating {} against {}",
            args.pred.display(),
            args.gt.display()
        )
    };
    let mut before = 0; // the scenes of the earlier batches
    let warnings = scene::stream_scenes::<anyhow::Error>(
        &args.pred,
        &opts_read,
        STREAM_BATCH,
        &mut |batch, lines| match evaluation.add(&batch, lines) {
            Ok(()) => {
                before += batch.len();
                Ok(())
            }
            // Name the prediction file's line, which the library does not know.
            Err(eval::EvalError::UnknownToken { token, index }) => {
                let in_batch = index - before;
                bail!(
                    "{}:{}: token: {token:?} is not in the ground truth {}",
                    args.pred.display(),
                    lines.get(in_batch).copied().unwrap_or(index + 1),
                    args.gt.display()
                )
            }
            Err(e) => Err(anyhow::Error::new(e).context(context())),
        },
    )?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    evaluation.finish().with_context(context)
}

/// The class list scene files are read with under `protocol` ([`Protocol::class_list`]).
pub(crate) fn classes_of(protocol: &Protocol) -> Result<ClassList> {
    Ok(protocol.class_list()?)
}

pub(crate) fn read(
    path: &Path,
    kind: SceneKind,
    classes: &ClassList,
) -> Result<scene::ReadOutcome> {
    let outcome = scene::read_scenes(path, &ReadOptions { kind, classes })?;
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    Ok(outcome)
}

/// The GT scenes of a dataset directory in one split (or all), with their visibility masks.
pub(crate) fn read_dataset(dir: &Path, split: &str) -> Result<(Vec<Scene>, Vec<Option<Mask>>)> {
    Ok(dataset::Dataset::open(dir)?.split_ground_truth(split)?)
}
