//! `bevgraph demo`: the whole system on the embedded default — a fresh synthetic validation
//! set, the demo model's predictions, both evaluation protocols and the HTML report.
//!
//! Each step is the command of the same name run as a library function on arguments parsed
//! by that command's own parser (so its defaults and checks apply), never a second process.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser};
use eval::{EvalOptions, Protocol};
use scene::SceneKind;

pub const EXAMPLES: &str = "\
Examples:
  bevgraph demo
  bevgraph demo --out /tmp/demo --samples 20
  bevgraph demo --checkpoint runs/small/best
  bevgraph demo --train          # trains the demo model afresh first (about an hour on 2 cores)

Writes into --out: data-seed<S>-n<N>/ (the synthetic validation set; reused when it is
already there, since the same seed gives the same bytes), pred.jsonl, metrics-stsu-v1.json,
metrics-openlane-v2.json, timings.json (the seconds of each step), and index.html with its
pictures in img/ (open it in a browser; it needs no network). The samples are synthesised with seed --seed (default 1001, not the
training data's seed 7), so the model has never seen them.";

/// The demo's data seed: not the training set's (7).
pub const DEMO_SEED: u64 = 1001;

/// The shipped demo model, relative to the repository root.
pub const DEMO_MODEL: &str = "models/demo";

/// The demo model's training config, relative to the repository root.
pub const TRAIN_CONFIG: &str = "configs/train/synth-small.toml";
/// The config of the demo model's refinement net (its refine stage), relative to the
/// repository root.
pub const REFINE_CONFIG: &str = "configs/refine/synth-small.toml";
/// The demo model's training set: `bevgraph synth --samples 4000 --seed 7 --size 400x224
/// --split val=0.075` (3,700 train and 300 validation samples).
pub const TRAIN_SEED: u64 = 7;
/// Samples of the training set.
pub const TRAIN_SAMPLES: u64 = 4000;
/// Image size of the training set.
pub const TRAIN_SIZE: &str = "400x224";
/// Split of the training set.
pub const TRAIN_SPLIT: &str = "val=0.075";

/// Arguments of `bevgraph demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR", default_value = "demo")]
    pub out: PathBuf,
    /// The model checkpoint (config.json + model.bpk). Default: the shipped demo model,
    /// models/demo in the repository.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// Validation samples to synthesise and evaluate.
    #[arg(long, value_name = "N", default_value_t = 40, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub samples: u64,
    /// Seed of the synthetic validation set (the demo model was trained on seed 7).
    #[arg(long, default_value_t = DEMO_SEED)]
    pub seed: u64,
    /// Samples drawn in the report (the best half and the worst half by M-F).
    #[arg(long, value_name = "N", default_value_t = crate::report::DEFAULT_REPORT_SAMPLES)]
    pub report_samples: usize,
    /// Train the demo model afresh first (its training set into OUT/train-data-seed7-n4000,
    /// `bevgraph train --config configs/train/synth-small.toml` into OUT/train-run, then its
    /// refinement net with `--stage refine --config configs/refine/synth-small.toml`, each
    /// resumed when interrupted) and show that one instead of the shipped model.
    #[arg(long, conflicts_with = "checkpoint")]
    pub train: bool,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Parses `argv` with the parser of command arguments `T`, as if given on the command line.
fn parse<T: Args>(name: &str, argv: &[String]) -> Result<T> {
    #[derive(Parser)]
    #[command(no_binary_name = true)]
    struct Wrap<T: Args> {
        #[command(flatten)]
        inner: T,
    }
    Wrap::<T>::try_parse_from(argv)
        .map(|w| w.inner)
        .with_context(|| format!("bevgraph {name} {}", argv.join(" ")))
}

fn path_arg(p: &Path) -> String {
    p.display().to_string()
}

/// The shipped demo model: `models/demo` under the working directory, else in the source
/// tree the binary was built from.
fn default_checkpoint() -> Option<PathBuf> {
    in_repository(DEMO_MODEL, Some(model::checkpoint::CONFIG_FILE))
}

/// Synthesises the dataset of `synth_argv` into `dir` unless it is already there (the same
/// seed gives the same bytes); returns whether it was reused.
fn ensure_dataset(dir: &Path, seed: u64, samples: u64, synth_argv: &[String]) -> Result<bool> {
    match dataset::Dataset::open(dir) {
        Ok(ds) if ds.meta.seed == Some(seed) && ds.samples.len() as u64 == samples => Ok(true),
        Ok(_) => bail!(
            "{}: holds another dataset than seed {seed} with {samples} samples; remove it or choose another --out",
            dir.display()
        ),
        Err(_) if dir.exists() => bail!(
            "{}: exists but is not a complete dataset (an interrupted demo?); remove it and run again",
            dir.display()
        ),
        Err(_) => {
            let args: crate::synth_cmd::SynthArgs = parse("synth", synth_argv)?;
            crate::synth_cmd::run(&args)?;
            Ok(false)
        }
    }
}

/// `rel` (a path of the repository) under the working directory, else in the source tree
/// the binary was built from.
fn in_repository(rel: &str, marker: Option<&str>) -> Option<PathBuf> {
    let here = PathBuf::from(rel);
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel);
    [here, built].into_iter().find(|p| match marker {
        Some(m) => p.join(m).is_file(),
        None => p.is_file(),
    })
}

/// Where `--train` keeps its training set and its run under `out`.
fn training_dirs(out: &Path) -> (PathBuf, PathBuf) {
    (
        out.join(format!("train-data-seed{TRAIN_SEED}-n{TRAIN_SAMPLES}")),
        out.join("train-run"),
    )
}

/// The `synth` and `train` arguments of `--train` (train resumes the run when `resume`).
fn training_argv(
    out: &Path,
    config: &Path,
    threads: usize,
    resume: bool,
) -> (Vec<String>, Vec<String>) {
    let (data, run) = training_dirs(out);
    let synth_argv: Vec<String> = [
        "--out",
        &path_arg(&data),
        "--samples",
        &TRAIN_SAMPLES.to_string(),
        "--seed",
        &TRAIN_SEED.to_string(),
        "--size",
        TRAIN_SIZE,
        "--split",
        TRAIN_SPLIT,
        "--threads",
        &threads.to_string(),
    ]
    .map(str::to_owned)
    .to_vec();
    (
        synth_argv,
        stage_argv(&[], &data, &run, config, threads, resume),
    )
}

/// `bevgraph train` arguments: `first` (the stage), the data and the run, then `--resume`
/// or `--config config`, and the threads.
fn stage_argv(
    first: &[&str],
    data: &Path,
    run: &Path,
    config: &Path,
    threads: usize,
    resume: bool,
) -> Vec<String> {
    let mut argv: Vec<String> = first.iter().map(|a| (*a).to_owned()).collect();
    argv.extend([
        "--data".to_owned(),
        path_arg(data),
        "--out".to_owned(),
        path_arg(run),
    ]);
    if resume {
        argv.push("--resume".into());
    } else {
        argv.extend(["--config".to_owned(), path_arg(config)]);
    }
    if threads > 0 {
        argv.extend(["--threads".to_owned(), threads.to_string()]);
    }
    argv
}

/// The `train --stage refine` arguments of `--train` (resuming the stage when `resume`).
fn refine_argv(out: &Path, config: &Path, threads: usize, resume: bool) -> Vec<String> {
    let (data, run) = training_dirs(out);
    stage_argv(&["--stage", "refine"], &data, &run, config, threads, resume)
}

/// Whether the refine stage in `refine_dir` has finished (its final evaluation is logged).
fn refine_finished(refine_dir: &Path) -> bool {
    std::fs::read_to_string(refine_dir.join(train::run::LOG_FILE))
        .is_ok_and(|log| log.contains("\"kind\":\"refine_eval\""))
}

/// A committed config of the demo model, found from the working directory.
fn demo_config(rel: &str) -> Result<PathBuf> {
    in_repository(rel, None).with_context(|| {
        format!("{rel}: a config of the demo model is missing (run from the repository root)")
    })
}

/// `--train`: synthesises the demo model's training set, trains it with its committed
/// config, then its refinement net (resuming an interrupted run or stage in the same
/// --out); returns the `best` checkpoint (whose run holds the refinement net).
fn train_demo_model(a: &DemoArgs) -> Result<PathBuf> {
    let t0 = Instant::now();
    let config = demo_config(TRAIN_CONFIG)?;
    let refine_config = demo_config(REFINE_CONFIG)?;
    let (data, run) = training_dirs(&a.out);
    let resume = run.join("last").is_dir();
    let (synth_argv, train_argv) = training_argv(&a.out, &config, a.threads, resume);
    if ensure_dataset(&data, TRAIN_SEED, TRAIN_SAMPLES, &synth_argv)? {
        crate::outln!("reusing the training set {}", data.display());
    }
    if resume {
        crate::outln!("resuming the training run {}", run.display());
    }
    let args: crate::train_cmd::TrainArgs = parse("train", &train_argv)?;
    crate::train_cmd::run(&args)?;
    let refine_dir = run.join(train::refine::REFINE_DIR);
    let refine_resume = refine_dir.join(train::run::CONFIG_FILE).exists();
    let refine = refine_argv(&a.out, &refine_config, a.threads, refine_resume);
    if refine_finished(&refine_dir) {
        crate::outln!("reusing the refinement net {}", refine_dir.display());
    } else {
        if refine_resume {
            crate::outln!("resuming the refine stage {}", refine_dir.display());
        }
        let args: crate::train_cmd::TrainArgs = parse("train", &refine)?;
        crate::train_cmd::run(&args)?;
    }
    crate::outln!(
        "trained the demo model in {:.1} min (bevgraph synth {} && bevgraph train {} && bevgraph train {})",
        t0.elapsed().as_secs_f64() / 60.0,
        synth_argv.join(" "),
        train_argv.join(" "),
        refine.join(" ")
    );
    Ok(run.join("best"))
}

/// Runs the demo.
pub fn run(a: &DemoArgs) -> Result<()> {
    let t_all = Instant::now();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let checkpoint = match &a.checkpoint {
        Some(c) => c.clone(),
        None if a.train => train_demo_model(a)?,
        None => default_checkpoint().with_context(|| {
            format!(
                "the demo model ({DEMO_MODEL}/ in the repository: config.json + model.bpk) is not there; pass a checkpoint with --checkpoint DIR, or train it with --train"
            )
        })?,
    };
    let threads = a.threads.to_string();

    // 1. The validation set (reused when this seed and size are already there).
    let t0 = Instant::now();
    let data = a.out.join(format!("data-seed{}-n{}", a.seed, a.samples));
    let synth_argv: Vec<String> = vec![
        "--out".into(),
        path_arg(&data),
        "--samples".into(),
        a.samples.to_string(),
        "--seed".into(),
        a.seed.to_string(),
        "--split".into(),
        "val=1.0".into(),
        "--threads".into(),
        threads.clone(),
    ];
    let reused = ensure_dataset(&data, a.seed, a.samples, &synth_argv)?;
    if reused {
        crate::outln!("reusing the validation set {}", data.display());
    }
    let t_synth = t0.elapsed().as_secs_f64();

    // 2. Predictions.
    let t0 = Instant::now();
    let pred_path = a.out.join("pred.jsonl");
    let predict_argv: Vec<String> = vec![
        "--checkpoint".into(),
        path_arg(&checkpoint),
        "--dataset".into(),
        path_arg(&data),
        "--split".into(),
        "val".into(),
        "--out".into(),
        path_arg(&pred_path),
    ];
    let args: crate::predict_cmd::PredictArgs = parse("predict", &predict_argv)?;
    crate::predict_cmd::run(&args)?;
    let t_predict = t0.elapsed().as_secs_f64();

    // 3. Both protocols.
    let t0 = Instant::now();
    let stsu = Protocol::builtin("stsu-v1")?;
    let openlane = Protocol::builtin("openlane-v2")?;
    let (gt, visibility) = crate::eval_cmd::read_dataset(&data, "val")?;
    let classes = crate::eval_cmd::classes_of(&stsu)?;
    let pred_read = crate::eval_cmd::read(&pred_path, SceneKind::Prediction, &classes)?;
    let pred = pred_read.scenes;
    // The refined semantic maps predict wrote beside pred.jsonl (when the model has a
    // refinement net), scored beside the raw boxes as `bevgraph eval` does.
    let maps = eval::MapSource {
        predictions: &pred_path,
        lines: &pred_read.lines,
    };
    let opts = EvalOptions {
        allow_missing: false,
        threads: a.threads,
    };
    let context = || {
        format!(
            "evaluating {} against {}",
            pred_path.display(),
            data.display()
        )
    };
    let stsu_report = eval::evaluate_with_maps(&gt, &pred, &visibility, Some(maps), &stsu, &opts)
        .with_context(context)?;
    let ol_report =
        eval::evaluate(&gt, &pred, &visibility, &openlane, &opts).with_context(context)?;
    for (name, r) in [("stsu-v1", &stsu_report), ("openlane-v2", &ol_report)] {
        let mut text = r.to_json_pretty();
        text.push('\n');
        scene::write_bytes_atomic(&a.out.join(format!("metrics-{name}.json")), text.as_bytes())?;
    }
    let t_eval = t0.elapsed().as_secs_f64();

    // 4. The report.
    let t0 = Instant::now();
    let ds = dataset::Dataset::open(&data)?;
    let model_readme = std::fs::read_to_string(checkpoint.join("README.md")).ok();
    let mut notes = Vec::new();
    if model_readme.is_none() {
        notes.push(format!(
            "The checkpoint {} has no README.md saying how it was made: its numbers say nothing about the shipped demo model.",
            checkpoint.display()
        ));
    }
    let mut about = vec![
        ("model".to_string(), checkpoint.display().to_string()),
        (
            "data".to_string(),
            format!(
                "{} synthetic validation samples, seed {} (the training set used seed 7)",
                gt.len(),
                a.seed
            ),
        ),
        (
            "synth".to_string(),
            format!("bevgraph synth {}", synth_argv.join(" ")),
        ),
        (
            "predict".to_string(),
            format!("bevgraph predict {}", predict_argv.join(" ")),
        ),
        (
            "eval".to_string(),
            format!(
                "bevgraph eval --gt {} --pred {} --protocol stsu-v1 | openlane-v2",
                data.display(),
                pred_path.display()
            ),
        ),
    ];
    if let Some(first) = model_readme
        .as_deref()
        .and_then(|t| t.lines().find(|l| !l.trim().is_empty()))
    {
        about.insert(
            1,
            (
                "model README".to_string(),
                first.trim_start_matches('#').trim().to_string(),
            ),
        );
    }
    let inputs = crate::report::ReportInputs {
        title: "bevgraph demo".into(),
        about,
        notes,
        our_dataset: format!(
            "{} synthetic validation samples (seed {})",
            gt.len(),
            a.seed
        ),
        gt: &gt,
        visibility: &visibility,
        pred: &pred,
        dataset: Some(&ds),
        stsu: Some((&stsu, &stsu_report)),
        openlane: Some(&ol_report),
        opts: &opts,
        cap: a.report_samples,
    };
    let files = crate::report::write(&a.out, &inputs)?;
    let t_report = t0.elapsed().as_secs_f64();
    let t_total = t_all.elapsed().as_secs_f64();
    // The timings, machine-readable (docs/bench/demo/ keeps the README's copy).
    let timings = serde_json::json!({
        "samples": gt.len(),
        "seed": a.seed,
        "dataset_reused": reused,
        "seconds": {
            "total": t_total,
            "synth": t_synth,
            "predict": t_predict,
            "eval": t_eval,
            "report": t_report,
        },
    });
    crate::bench_model::write_report(&a.out.join("timings.json"), &timings)?;

    crate::outln!(
        "\nbevgraph demo: {} samples in {:.1} s (synth {t_synth:.1} s{}, predict {t_predict:.1} s, eval {t_eval:.1} s, report {t_report:.1} s)",
        gt.len(),
        t_total,
        if reused { ", reused" } else { "" }
    );
    crate::outln!("headline (values in %, as in the report):");
    crate::report::print_headline(Some(&stsu_report), Some(&ol_report));
    crate::outln!("\nreport: {}", files.index.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_are_parsed_by_the_commands_own_parser() {
        let argv: Vec<String> = ["--out", "/tmp/x", "--samples", "3", "--split", "val=1.0"]
            .map(String::from)
            .to_vec();
        let s: crate::synth_cmd::SynthArgs = parse("synth", &argv).expect("synth args");
        assert_eq!(s.samples, 3);
        assert_eq!(s.split, 1.0);
        // The command's defaults apply.
        assert_eq!(s.rig.size(s.size), (800, 448));
        let bad: Result<crate::synth_cmd::SynthArgs> =
            parse("synth", &["--samples".to_string(), "x".to_string()]);
        let msg = format!("{:#}", bad.expect_err("bad"));
        assert!(msg.starts_with("bevgraph synth --samples x"), "{msg}");
    }

    #[test]
    fn the_training_commands_of_train_parse_and_match_the_config() {
        let config = in_repository(TRAIN_CONFIG, None).expect("the committed config");
        let cfg = train::config::TrainConfig::load(&config).expect("loads");
        assert_eq!(
            cfg.seed, TRAIN_SEED,
            "the demo model's data and run share seed 7"
        );
        for resume in [false, true] {
            let (synth, train) = training_argv(Path::new("/tmp/d"), &config, 2, resume);
            let s: crate::synth_cmd::SynthArgs = parse("synth", &synth).expect("synth args");
            assert_eq!(
                (s.samples as u64, s.seed, s.rig.size(s.size)),
                (TRAIN_SAMPLES, TRAIN_SEED, (400, 224))
            );
            let t: crate::train_cmd::TrainArgs = parse("train", &train).expect("train args");
            assert_eq!(t.resume, resume);
            assert_eq!(t.config.is_some(), !resume);
            assert_eq!(t.out, Path::new("/tmp/d/train-run"));
            let refine = in_repository(REFINE_CONFIG, None).expect("the committed config");
            train::refine::RefineTrainConfig::load(&refine).expect("loads");
            let r: crate::train_cmd::TrainArgs = parse(
                "train",
                &refine_argv(Path::new("/tmp/d"), &refine, 2, resume),
            )
            .expect("refine args");
            assert_eq!(r.stage, crate::train_cmd::TrainStage::Refine);
            assert_eq!((r.resume, r.config.is_some()), (resume, !resume));
            assert_eq!((r.out, r.data), (t.out, t.data));
        }
    }

    #[test]
    fn a_refine_stage_is_finished_when_its_evaluation_is_logged() {
        let tmp = tempfile::tempdir().expect("tmp");
        assert!(!refine_finished(tmp.path()), "no log");
        let log = tmp.path().join(train::run::LOG_FILE);
        std::fs::write(&log, "{\"kind\":\"refine_step\",\"step\":0}\n").expect("write");
        assert!(!refine_finished(tmp.path()), "steps only");
        std::fs::write(
            &log,
            "{\"kind\":\"refine_step\",\"step\":0}\n{\"kind\":\"refine_eval\",\"samples\":3}\n",
        )
        .expect("write");
        assert!(refine_finished(tmp.path()));
    }
}
