//! Crash safety (issue 10): `bevgraph synth`, `prepare`, `train` (both stages) and
//! `predict` are killed
//! with SIGKILL at seeded random moments spread over their run time (the time of an
//! uninterrupted run of the same command), and after every kill each file on disk is checked:
//! absent, the old complete file, or a new complete, valid one — byte-identical to the
//! uninterrupted run's where the command is deterministic, parsed where it is not known in
//! advance (intermediate checkpoints load, their state parses, log lines match the
//! uninterrupted run's). The only other files allowed are the hidden temporary files of
//! `scene::write_atomic` (`.NAME.XXXXXX.tmp`, beside an output they belong to), the
//! checkpoint being written (`RUN/.NAME.tmp/`), the previous checkpoint during its swap
//! (`RUN/.NAME.old/`) and prepare's part files; no reader takes them for outputs.
//!
//! The commands are then run again until one run finishes: `prepare` continues from its
//! finished chunks, `train --resume` from `RUN/last` (the refine stage from
//! `RUN/refine/last`), `synth` and `predict` start over
//! (they do not resume); each chain ends with the uninterrupted run's bytes — for `train`,
//! the same weights bit for bit (a `.bpk` file also holds parameter ids, random in every
//! process) and the same log up to its timings. A run killed before its first checkpoint
//! is resumed too: `--resume` starts it again from step 0. Every process runs with
//! `RAYON_NUM_THREADS=1`.
//!
//! By default each command is killed at least 20 times after it has started writing (more
//! kills land before), on tiny inputs; `BEVGRAPH_HEAVY_TESTS=1` makes it 100.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{ok, s, tiny_checkpoint_seeded, tree};

/// Kills per command.
fn kills_wanted() -> usize {
    if testkit::heavy() { 100 } else { 20 }
}

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bevgraph"));
    c.args(args)
        .env_remove("RUST_LOG")
        .env("RAYON_NUM_THREADS", "1");
    c
}

/// Runs `args` to the end and returns its wall time.
fn timed(args: &[&str]) -> Duration {
    let t0 = Instant::now();
    ok(command(args).output().expect("run bevgraph"));
    t0.elapsed()
}

/// Runs commands and kills them at seeded random moments in `[0, spread)`, where
/// `spread` is an uninterrupted run's time.
struct Killer {
    rng: geom::Rng,
    /// The uninterrupted run's time.
    measured: Duration,
    /// The kills fall in `[0, spread)`.
    spread: Duration,
    /// Runs that the kill hit while running.
    killed: usize,
    /// Of those, runs killed before they had written anything.
    early: usize,
    /// Runs that had finished (successfully) before their kill.
    finished: usize,
    log: PathBuf,
}

impl Killer {
    fn new(seed: u64, spread: Duration, log: PathBuf) -> Self {
        Killer {
            rng: geom::Rng::new(seed),
            measured: spread,
            spread,
            killed: 0,
            early: 0,
            finished: 0,
            log,
        }
    }

    /// Whether the test has its kills: `kills_wanted` of runs that had written something.
    fn done(&self) -> bool {
        self.killed - self.early >= kills_wanted()
    }

    /// Runs `args` and sends SIGKILL after a random delay. True if the process was still
    /// running (it died of the signal); false if it had finished first, successfully.
    /// A run killed before `out` existed stretches the spread by a tenth (a loaded machine
    /// runs the command slower than the uninterrupted run that measured it), a run that
    /// finished first shrinks it by as much.
    fn run(&mut self, args: &[&str], out: &Path) -> bool {
        use std::os::unix::process::ExitStatusExt;
        // Stratified: run k is killed in the k-th of n equal slices of the run time, so
        // that the kills cover it from the start to the end.
        let n = kills_wanted();
        let slot = (self.killed + self.finished) % n;
        let delay = self
            .spread
            .mul_f64((slot as f64 + self.rng.uniform()) / n as f64);
        let stderr = std::fs::File::create(&self.log).expect("stderr file");
        let mut child = command(args)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("spawn bevgraph");
        std::thread::sleep(delay);
        // `kill` on a process that exited but is not yet reaped is harmless: the status
        // below tells whether the signal killed it.
        child.kill().expect("send SIGKILL");
        let status = child.wait().expect("wait for bevgraph");
        if status.signal() == Some(9) {
            self.killed += 1;
            if !out.exists() {
                self.early += 1;
                self.stretch(1.1);
            }
            return true;
        }
        assert!(
            status.success(),
            "bevgraph {} failed after a kill: {status}\n{}",
            args.join(" "),
            std::fs::read_to_string(&self.log).unwrap_or_default()
        );
        self.finished += 1;
        self.stretch(1.0 / 1.1);
        false
    }

    /// Scales the spread by `factor`, within half and four times the measured run time.
    fn stretch(&mut self, factor: f64) {
        self.spread = self
            .spread
            .mul_f64(factor)
            .clamp(self.measured / 2, self.measured * 4);
    }

    /// Fails a test that cannot reach its kills (every run finished before its kill).
    fn check_progress(&self, attempts: usize) {
        assert!(
            attempts < 20 * kills_wanted(),
            "{attempts} runs gave only {} kills: the commands finish too fast to be killed",
            self.killed
        );
    }
}

/// A temporary file of an atomic write (`.NAME.XXXXXX.tmp`, `scene::write_atomic`) or a
/// directory being written (`.NAME.tmp`): hidden and ending in `.tmp`.
fn is_temp(rel: &Path) -> bool {
    rel.components().any(|c| {
        let c = c.as_os_str().to_string_lossy();
        c.starts_with('.') && c.ends_with(".tmp")
    })
}

/// The output a temporary file belongs to: `dir/.NAME.XXXXXX.tmp` -> `dir/NAME`.
fn temp_target(rel: &Path) -> Option<PathBuf> {
    let name = rel.file_name()?.to_str()?;
    let inner = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (target, random) = inner.rsplit_once('.')?;
    (random.len() >= 6).then(|| rel.with_file_name(target))
}

/// The files under `dir` that are not temporary files, and the temporary ones (every
/// one checked to be a temporary file of one of `outputs`, or inside a directory being
/// written).
fn split_temps(
    dir: &Path,
    outputs: &dyn Fn(&Path) -> bool,
    context: &str,
) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    if !dir.exists() {
        return files; // killed before it was made
    }
    for (rel, bytes) in tree(dir) {
        if !is_temp(&rel) {
            files.insert(rel, bytes);
            continue;
        }
        let in_temp_dir = rel
            .parent()
            .is_some_and(|p| p.components().any(|c| is_temp(Path::new(c.as_os_str()))));
        let owner = temp_target(&rel);
        assert!(
            in_temp_dir || owner.as_deref().is_some_and(outputs),
            "{context}: {} is neither an output nor the temporary file of one",
            rel.display()
        );
    }
    files
}

/// Asserts that every file of `found` is byte-identical to one of the versions `allowed`
/// holds for its path (files not in `allowed` go to `other`, which must accept them).
fn check_versions(
    found: &BTreeMap<PathBuf, Vec<u8>>,
    allowed: &[&BTreeMap<PathBuf, Vec<u8>>],
    other: &mut dyn FnMut(&Path, &[u8]) -> bool,
    context: &str,
) {
    for (rel, bytes) in found {
        let versions: Vec<&Vec<u8>> = allowed.iter().filter_map(|a| a.get(rel)).collect();
        if versions.is_empty() {
            assert!(
                other(rel, bytes),
                "{context}: unexpected file {}",
                rel.display()
            );
        } else {
            assert!(
                versions.contains(&bytes),
                "{context}: {} ({} bytes) is not a complete version of the file",
                rel.display(),
                bytes.len()
            );
        }
    }
}

/// Asserts that `found` is exactly `want` (the end of a chain).
fn check_complete(
    found: &BTreeMap<PathBuf, Vec<u8>>,
    want: &BTreeMap<PathBuf, Vec<u8>>,
    context: &str,
) {
    let (a, b): (BTreeSet<_>, BTreeSet<_>) = (found.keys().collect(), want.keys().collect());
    assert!(
        a == b,
        "{context}: the files differ from an uninterrupted run's: extra {:?}, missing {:?}",
        a.difference(&b).collect::<Vec<_>>(),
        b.difference(&a).collect::<Vec<_>>()
    );
    for (rel, bytes) in want {
        assert!(
            &found[rel] == bytes,
            "{context}: {} differs from the uninterrupted run's",
            rel.display()
        );
    }
}

/// Whether `rel` names a file of the one dataset format (or prepare's summary and state).
fn dataset_file(rel: &Path) -> bool {
    let top = rel
        .components()
        .next()
        .map(|c| c.as_os_str().to_string_lossy());
    match top.as_deref() {
        Some("images" | "masks" | ".prepare") => true,
        Some(_) => rel.parent() == Some(Path::new("")),
        None => false,
    }
}

fn synth_args(out: &Path) -> Vec<String> {
    [
        "synth",
        "--out",
        s(out),
        "--samples",
        "6",
        "--seed",
        "21",
        "--size",
        "160x90",
        "--threads",
        "1",
    ]
    .map(str::to_owned)
    .to_vec()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn synth_killed_at_random_moments_leaves_whole_files_and_reruns_to_the_same_bytes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let reference_dir = tmp.path().join("reference");
    let spread = timed(&strs(&synth_args(&reference_dir)));
    let reference = tree(&reference_dir);
    assert!(
        reference.len() >= 14,
        "dataset.json, samples.jsonl, 6 images, 6 masks"
    );

    let mut killer = Killer::new(1, spread, tmp.path().join("stderr"));
    let (mut chain, mut attempts, mut chains_done) = (0, 0, 0);
    while !killer.done() {
        attempts += 1;
        killer.check_progress(attempts);
        let dir = tmp.path().join(format!("chain{chain}"));
        let killed = killer.run(&strs(&synth_args(&dir)), &dir);
        let context = format!("synth, chain {chain}, run {attempts}");
        let files = split_temps(&dir, &dataset_file, &context);
        check_versions(&files, &[&reference], &mut |_, _| false, &context);
        if dir.join("dataset.json").exists() {
            // dataset.json is written last: the dataset is whole, and opens.
            dataset::Dataset::open(&dir).unwrap_or_else(|e| panic!("{context}: {e}"));
            check_complete(&files, &reference, &context);
        }
        if !killed {
            check_complete(&files, &reference, &context);
        }
        // synth does not resume: it starts over in a directory a kill left without an index;
        // a new chain starts once the dataset is whole (or samples.jsonl is, without its
        // dataset.json: a fresh synth refuses that directory, naming samples.jsonl).
        if dir.join("samples.jsonl").exists() {
            chain += 1;
            chains_done += 1;
        }
    }
    // The last chain: run again, uninterrupted, over what the kills left.
    let dir = tmp.path().join(format!("chain{chain}"));
    ok(command(&strs(&synth_args(&dir)))
        .output()
        .expect("run bevgraph"));
    let context = "synth, the run after the last kill";
    check_complete(
        &split_temps(&dir, &dataset_file, context),
        &reference,
        context,
    );
    eprintln!(
        "synth: {} kills ({} before any output) over {:?}, {} runs finished first, {chains_done} chains ended whole",
        killer.killed, killer.early, killer.spread, killer.finished
    );
}

/// `export-nuscenes` into `root` (a tiny nuScenes release, read by `prepare nuscenes`).
fn export_nuscenes(root: &Path) {
    ok(command(&[
        "export-nuscenes",
        "--out",
        s(root),
        "--samples",
        "6",
        "--seed",
        "5",
        "--size",
        "320x180",
        "--threads",
        "1",
    ])
    .output()
    .expect("run bevgraph"));
}

fn prepare_args(root: &Path, out: &Path) -> Vec<String> {
    [
        "prepare",
        "nuscenes",
        "--dataroot",
        s(root),
        "--out",
        s(out),
        "--chunk-size",
        "1",
        "--threads",
        "2",
    ]
    .map(str::to_owned)
    .to_vec()
}

#[test]
fn prepare_killed_at_random_moments_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("nusc");
    export_nuscenes(&root);
    let reference_dir = tmp.path().join("reference");
    let spread = timed(&strs(&prepare_args(&root, &reference_dir)));
    let reference = tree(&reference_dir);
    let lines: BTreeSet<String> = String::from_utf8_lossy(&reference[Path::new("samples.jsonl")])
        .lines()
        .map(str::to_owned)
        .collect();
    assert_eq!(lines.len(), 6, "six samples");

    // A part file (one chunk of one sample) holds its sample's line of samples.jsonl.
    let part = |rel: &Path, bytes: &[u8]| {
        let name = rel.file_name().map(|n| n.to_string_lossy().into_owned());
        rel.parent() == Some(Path::new(".prepare"))
            && name.is_some_and(|n| n.starts_with("part-") && n.ends_with(".jsonl"))
            && std::str::from_utf8(bytes)
                .is_ok_and(|t| !t.is_empty() && t.lines().all(|l| lines.contains(l)))
    };
    let mut killer = Killer::new(2, spread, tmp.path().join("stderr"));
    let (mut chain, mut attempts, mut resumed) = (0, 0, 0);
    while !killer.done() {
        attempts += 1;
        killer.check_progress(attempts);
        let dir = tmp.path().join(format!("chain{chain}"));
        if dir.exists() {
            resumed += 1;
        }
        let killed = killer.run(&strs(&prepare_args(&root, &dir)), &dir);
        let context = format!("prepare, chain {chain}, run {attempts}");
        let files = split_temps(&dir, &dataset_file, &context);
        check_versions(&files, &[&reference], &mut |r, b| part(r, b), &context);
        if dir.join("prepare-summary.json").exists() {
            assert!(
                dir.join("dataset.json").exists(),
                "{context}: a summary without its dataset"
            );
        }
        if dir.join("dataset.json").exists() {
            dataset::Dataset::open(&dir).unwrap_or_else(|e| panic!("{context}: {e}"));
        }
        if !killed {
            // The run that finished continued from the chunks of the killed ones.
            check_complete(&files, &reference, &context);
            chain += 1;
        }
    }
    let dir = tmp.path().join(format!("chain{chain}"));
    resumed += usize::from(dir.exists());
    ok(command(&strs(&prepare_args(&root, &dir)))
        .output()
        .expect("run bevgraph"));
    let context = "prepare, the run after the last kill";
    check_complete(
        &split_temps(&dir, &dataset_file, context),
        &reference,
        context,
    );
    eprintln!(
        "prepare: {} kills ({} before any output) over {:?}, {} runs finished first, {resumed} runs resumed a killed one, {chain} chains ended",
        killer.killed, killer.early, killer.spread, killer.finished
    );
}

/// A tiny synthetic dataset for the training and prediction runs (12 samples, 3 val).
fn tiny_dataset(dir: &Path) {
    ok(command(&[
        "synth",
        "--out",
        s(dir),
        "--samples",
        "12",
        "--seed",
        "4",
        "--size",
        "112x64",
        "--split",
        "val=0.25",
        "--threads",
        "1",
    ])
    .output()
    .expect("run bevgraph"));
}

const TINY_CONFIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/train/synth-tiny.toml"
);

/// `train` of 12 steps (checkpoints and validations every 3), fresh or resumed.
fn train_args(data: &Path, out: &Path, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--config",
        TINY_CONFIG,
        "--data",
        s(data),
        "--out",
        s(out),
        "--steps",
        "12",
        "--threads",
        "1",
    ]
    .map(str::to_owned)
    .to_vec();
    if resume {
        a.push("--resume".into());
    }
    a
}

/// A log line without its timings (the only part of a run that is not reproducible).
fn untimed(line: &str) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(line).expect("a JSON log line");
    if let Some(o) = v.as_object_mut() {
        for key in ["step_s", "wait_s", "samples_per_s", "seconds"] {
            o.remove(key);
        }
    }
    v
}

/// The log's lines by (kind, step), timings removed.
fn log_lines(bytes: &[u8], context: &str) -> Vec<((String, u64), serde_json::Value)> {
    let text = std::str::from_utf8(bytes).unwrap_or_else(|e| panic!("{context}: log: {e}"));
    text.lines()
        .map(|l| {
            let v = untimed(l);
            let kind = v["kind"].as_str().unwrap_or_default().to_owned();
            let step = v["step"]
                .as_u64()
                .unwrap_or_else(|| panic!("{context}: a log line without a step: {l}"));
            ((kind, step), v)
        })
        .collect()
}

/// Every float tensor of the checkpoint in `dir` (parameters and batch-norm statistics):
/// the weights, without the parameter ids a `.bpk` file holds (random in every process).
fn weights(dir: &Path, context: &str) -> Vec<Vec<f32>> {
    let (net, _) = model::checkpoint::load(dir, &burn::prelude::Device::flex())
        .unwrap_or_else(|e| panic!("{context}: {} does not load: {e}", dir.display()));
    float_tensors(&net)
}

/// Every float tensor of `net`, in visiting order.
fn float_tensors<M: burn::module::Module>(net: &M) -> Vec<Vec<f32>> {
    use burn::prelude::*;
    struct Collect<'a>(&'a mut Vec<Vec<f32>>);
    impl burn::module::ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            self.0
                .push(p.val().into_data().try_to_vec::<f32>().expect("f32"));
        }
    }
    let mut out = Vec::new();
    net.visit(&mut Collect(&mut out));
    out
}

/// Checks a checkpoint directory of a run: it loads and its state parses; returns its step.
fn checkpoint_step(dir: &Path, context: &str) -> u64 {
    weights(dir, context);
    let state = std::fs::read_to_string(dir.join(train::run::STATE_FILE))
        .unwrap_or_else(|e| panic!("{context}: {}: {e}", dir.display()));
    let state: train::run::TrainState = serde_json::from_str(&state)
        .unwrap_or_else(|e| panic!("{context}: {}: state: {e}", dir.display()));
    state.step
}

/// The training run in `dir` after a kill: the config is the uninterrupted run's, the
/// checkpoints load (`NAME`, or `.NAME.old` while `NAME` is being swapped), the log's lines
/// are the uninterrupted run's and cover every step of `last`.
fn check_run(dir: &Path, reference: &BTreeMap<PathBuf, Vec<u8>>, context: &str) {
    let is_output = |rel: &Path| {
        let top = rel
            .components()
            .next()
            .map(|c| c.as_os_str().to_string_lossy());
        matches!(
            top.as_deref(),
            Some("train.json" | "log.jsonl" | "last" | "best" | ".last.old" | ".best.old")
        )
    };
    let files = split_temps(dir, &is_output, context);
    let config = Path::new(train::run::CONFIG_FILE);
    if let Some(bytes) = files.get(config) {
        assert!(bytes == &reference[config], "{context}: train.json differs");
    }
    let want: BTreeMap<_, _> = log_lines(&reference[Path::new(train::run::LOG_FILE)], "reference")
        .into_iter()
        .collect();
    let mut steps = 0;
    if let Some(bytes) = files.get(Path::new(train::run::LOG_FILE)) {
        for (key, line) in log_lines(bytes, context) {
            // Each resume logs its own start line (the device it opened), which the
            // uninterrupted run has only at step 0.
            if key.0 == "start" && key.1 > 0 {
                continue;
            }
            assert!(
                want.get(&key) == Some(&line),
                "{context}: log line {key:?} differs from the uninterrupted run's"
            );
            steps += u64::from(key.0 == "step");
        }
    }
    for name in [train::run::LAST, train::run::BEST] {
        let (cur, old) = (dir.join(name), dir.join(format!(".{name}.old")));
        let found = if cur.is_dir() { cur } else { old };
        if found.is_dir() {
            let step = checkpoint_step(&found, context);
            assert!(
                step > 0 && step <= 12 && step.is_multiple_of(3),
                "{context}: {} at step {step}",
                found.display()
            );
            if name == train::run::LAST {
                assert!(
                    found.join(train::run::OPTIMIZER_FILE).is_file(),
                    "{context}: {} without its optimizer state",
                    found.display()
                );
                assert!(
                    steps >= step,
                    "{context}: the log has {steps} steps, {} is at step {step}",
                    found.display()
                );
            }
        }
    }
}

/// The files of an uninterrupted run that a resumed chain must reproduce byte for byte:
/// all but the log (its timings differ) and the `.bpk` files (they hold random parameter
/// ids: [`same_run`] compares the weights).
fn exact_files(files: &BTreeMap<PathBuf, Vec<u8>>) -> BTreeMap<PathBuf, Vec<u8>> {
    files
        .iter()
        .filter(|(rel, _)| {
            rel.as_path() != Path::new(train::run::LOG_FILE)
                && rel.extension().is_none_or(|e| e != "bpk")
        })
        .map(|(r, b)| (r.clone(), b.clone()))
        .collect()
}

/// Asserts that the run in `dir` ended as the uninterrupted one in `reference_dir`: the
/// same files, byte for byte but for the weights (equal bit for bit) and the log (equal
/// up to its timings).
fn same_run(dir: &Path, reference_dir: &Path, context: &str) {
    let files = split_temps(dir, &|_| true, context);
    let reference = tree(reference_dir);
    check_complete(&exact_files(&files), &exact_files(&reference), context);
    let keys = |f: &BTreeMap<PathBuf, Vec<u8>>| f.keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(&files), keys(&reference), "{context}: other files");
    for name in [train::run::LAST, train::run::BEST] {
        assert!(
            weights(&dir.join(name), context) == weights(&reference_dir.join(name), context),
            "{context}: the weights of {name} differ from the uninterrupted run's"
        );
    }
    // Up to the start lines of the resumes (see check_run).
    let log = |f: &BTreeMap<PathBuf, Vec<u8>>| {
        let mut lines = log_lines(&f[Path::new(train::run::LOG_FILE)], context);
        lines.retain(|((kind, step), _)| kind != "start" || *step == 0);
        lines
    };
    assert!(log(&files) == log(&reference), "{context}: the log differs");
}

#[test]
fn train_killed_at_random_moments_resumes_to_the_same_weights() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let reference_dir = tmp.path().join("reference");
    let spread = timed(&strs(&train_args(&data, &reference_dir, false)));
    let reference = tree(&reference_dir);
    assert!(reference.contains_key(Path::new("last/model.bpk")));

    let mut killer = Killer::new(3, spread, tmp.path().join("stderr"));
    let (mut chain, mut attempts, mut resumed) = (0, 0, 0);
    while !killer.done() {
        attempts += 1;
        killer.check_progress(attempts);
        let dir = tmp.path().join(format!("chain{chain}"));
        // `--resume` continues from RUN/last, or starts afresh from RUN/train.json when the
        // kill fell before the first checkpoint.
        let resume = dir.join(train::run::CONFIG_FILE).exists();
        resumed += usize::from(resume);
        let killed = killer.run(&strs(&train_args(&data, &dir, resume)), &dir);
        let context = format!("train, chain {chain}, run {attempts}");
        check_run(&dir, &reference, &context);
        if !killed {
            same_run(&dir, &reference_dir, &context);
            chain += 1;
        }
    }
    let dir = tmp.path().join(format!("chain{chain}"));
    let resume = dir.join(train::run::CONFIG_FILE).exists();
    resumed += usize::from(resume);
    ok(command(&strs(&train_args(&data, &dir, resume)))
        .output()
        .expect("run bevgraph"));
    same_run(&dir, &reference_dir, "train, the run after the last kill");
    eprintln!(
        "train: {} kills ({} before any output) over {:?}, {} runs finished first, {resumed} resumed runs, {chain} chains ended",
        killer.killed, killer.early, killer.spread, killer.finished
    );
}

const REFINE_TINY_CONFIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/refine/synth-tiny.toml"
);

/// `train --stage refine` of 4 steps (checkpoints every 2) on the main run in `run`.
fn refine_args(data: &Path, run: &Path, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--stage",
        "refine",
        "--data",
        s(data),
        "--out",
        s(run),
        "--steps",
        "4",
        "--threads",
        "1",
    ]
    .map(str::to_owned)
    .to_vec();
    if resume {
        a.push("--resume".into());
    } else {
        a.extend(["--config".to_owned(), REFINE_TINY_CONFIG.to_owned()]);
    }
    a
}

/// The refinement net's weights in `dir` (see [`weights`]).
fn refine_weights(dir: &Path, context: &str) -> Vec<Vec<f32>> {
    let (net, _) = model::refine::load(dir, &burn::prelude::Device::flex())
        .unwrap_or_else(|e| panic!("{context}: {} does not load: {e}", dir.display()));
    float_tensors(&net)
}

/// Writes the files of `files` under `dir`.
fn write_tree(dir: &Path, files: &BTreeMap<PathBuf, Vec<u8>>) {
    for (rel, bytes) in files {
        let p = dir.join(rel);
        std::fs::create_dir_all(p.parent().expect("a parent")).expect("mkdir");
        std::fs::write(&p, bytes).expect("write");
    }
}

/// The refine stage in `refine_dir` after a kill: its config is the uninterrupted stage's,
/// its checkpoint (`last`, or `.last.old` during a swap) loads at step 2 or 4
/// with its optimizer state, and its log's step lines are the uninterrupted stage's and
/// cover the checkpoint.
fn check_refine(refine_dir: &Path, reference: &BTreeMap<PathBuf, Vec<u8>>, context: &str) {
    let files = split_temps(refine_dir, &|_| true, context);
    let config = Path::new(train::run::CONFIG_FILE);
    if let Some(bytes) = files.get(config) {
        assert!(bytes == &reference[config], "{context}: train.json differs");
    }
    let steps = |bytes: &[u8]| -> Vec<serde_json::Value> {
        let text = std::str::from_utf8(bytes).expect("a UTF-8 log");
        text.lines()
            .map(untimed)
            .filter(|v| v["kind"] == "refine_step")
            .collect()
    };
    let want = steps(&reference[Path::new(train::run::LOG_FILE)]);
    let logged = files
        .get(Path::new(train::run::LOG_FILE))
        .map_or_else(Vec::new, |b| steps(b));
    assert!(
        want.starts_with(&logged),
        "{context}: the log's steps differ from the uninterrupted stage's"
    );
    let (cur, old) = (
        refine_dir.join(train::run::LAST),
        refine_dir.join(format!(".{}.old", train::run::LAST)),
    );
    let found = if cur.is_dir() { cur } else { old };
    if found.is_dir() {
        refine_weights(&found, context);
        let state = std::fs::read_to_string(found.join(train::run::STATE_FILE))
            .unwrap_or_else(|e| panic!("{context}: {}: {e}", found.display()));
        let state: train::run::TrainState = serde_json::from_str(&state).expect("state");
        assert!(
            state.step > 0 && state.step <= 4 && state.step.is_multiple_of(2),
            "{context}: the refine checkpoint at step {}",
            state.step
        );
        assert!(
            found.join(train::run::OPTIMIZER_FILE).is_file(),
            "{context}"
        );
        assert!(logged.len() as u64 >= state.step, "{context}: log behind");
    }
}

#[test]
fn refine_stage_killed_at_random_moments_resumes_to_the_same_weights() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    // One main run (its RUN/last, which the tiny refine preset freezes) for every chain.
    let main = tmp.path().join("main");
    ok(command(&strs(&train_args(&data, &main, false)))
        .output()
        .expect("run bevgraph"));
    let main_files = tree(&main);
    let reference_dir = tmp.path().join("reference");
    write_tree(&reference_dir, &main_files);
    let spread = timed(&strs(&refine_args(&data, &reference_dir, false)));
    let reference_refine = reference_dir.join(train::refine::REFINE_DIR);
    let reference = tree(&reference_refine);
    let want = refine_weights(&reference_refine.join(train::run::LAST), "reference");
    let eval_line = |dir: &Path| {
        let log = std::fs::read_to_string(dir.join(train::run::LOG_FILE)).expect("log");
        log.lines()
            .map(untimed)
            .filter(|v| v["kind"] == "refine_eval")
            .collect::<Vec<_>>()
    };
    let want_eval = eval_line(&reference_refine);
    assert_eq!(want_eval.len(), 1, "the stage ends with its evaluation");

    let mut killer = Killer::new(5, spread, tmp.path().join("stderr"));
    let (mut chain, mut attempts, mut resumed) = (0, 0, 0);
    let finish = |chain: usize, context: &str| {
        let run = tmp.path().join(format!("chain{chain}"));
        let refine = run.join(train::refine::REFINE_DIR);
        assert!(
            refine_weights(&refine.join(train::run::LAST), context) == want,
            "{context}: the refinement net differs from the uninterrupted stage's"
        );
        assert!(
            eval_line(&refine) == want_eval,
            "{context}: the evaluation differs"
        );
        assert!(
            main_files
                == tree(&run)
                    .into_iter()
                    .filter(|(r, _)| !r.starts_with(train::refine::REFINE_DIR))
                    .collect::<BTreeMap<_, _>>(),
            "{context}: the main run changed"
        );
    };
    while !killer.done() {
        attempts += 1;
        killer.check_progress(attempts);
        let run = tmp.path().join(format!("chain{chain}"));
        if !run.exists() {
            write_tree(&run, &main_files);
        }
        let refine = run.join(train::refine::REFINE_DIR);
        // `--resume` continues from RUN/refine/last, or starts afresh from
        // RUN/refine/train.json when the kill fell before the first checkpoint.
        let resume = refine.join(train::run::CONFIG_FILE).exists();
        resumed += usize::from(resume);
        let killed = killer.run(&strs(&refine_args(&data, &run, resume)), &refine);
        let context = format!("refine, chain {chain}, run {attempts}");
        check_refine(&refine, &reference, &context);
        if !killed {
            finish(chain, &context);
            chain += 1;
        }
    }
    let run = tmp.path().join(format!("chain{chain}"));
    if !run.exists() {
        write_tree(&run, &main_files);
    }
    let resume = run
        .join(train::refine::REFINE_DIR)
        .join(train::run::CONFIG_FILE)
        .exists();
    resumed += usize::from(resume);
    ok(command(&strs(&refine_args(&data, &run, resume)))
        .output()
        .expect("run bevgraph"));
    finish(chain, "refine, the run after the last kill");
    eprintln!(
        "refine: {} kills ({} before any output) over {:?}, {} runs finished first, {resumed} resumed runs, {chain} chains ended",
        killer.killed, killer.early, killer.spread, killer.finished
    );
}

/// `predict` of every sample with a checkpoint, pictures included.
fn predict_args(checkpoint: &Path, data: &Path, out: &Path) -> Vec<String> {
    [
        "predict",
        "--checkpoint",
        s(checkpoint),
        "--dataset",
        s(data),
        "--split",
        "all",
        "--batch",
        "2",
        "--limit",
        "6",
        "--out",
        s(&out.join("pred.jsonl")),
        "--viz",
        s(&out.join("viz")),
    ]
    .map(str::to_owned)
    .to_vec()
}

#[test]
fn predict_killed_at_random_moments_leaves_the_old_or_the_new_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    // Two checkpoints give two versions of every output: the old one and the new one.
    let checkpoints = [tmp.path().join("ck-a"), tmp.path().join("ck-b")];
    let mut versions = Vec::new();
    let mut spread = Duration::ZERO; // the second (warm) run's time
    for (k, ck) in checkpoints.iter().enumerate() {
        tiny_checkpoint_seeded(ck, 3 + k as u64);
        let out = tmp.path().join(format!("reference-{k}"));
        spread = timed(&strs(&predict_args(ck, &data, &out)));
        let files = tree(&out);
        let classes = scene::ClassList::paper();
        let read = scene::read_scenes(
            &out.join("pred.jsonl"),
            &scene::ReadOptions::prediction(&classes),
        )
        .expect("the predictions read back");
        assert_eq!(read.scenes.len(), 6, "a scene per sample (--limit 6)");
        versions.push(files);
    }
    assert!(
        versions[0] != versions[1],
        "the two checkpoints predict alike"
    );

    let out = tmp.path().join("out");
    let is_output = |rel: &Path| versions.iter().any(|v| v.contains_key(rel));
    let mut killer = Killer::new(4, spread, tmp.path().join("stderr"));
    let (mut attempts, mut target) = (0, 0);
    while !killer.done() {
        attempts += 1;
        killer.check_progress(attempts);
        let killed = killer.run(
            &strs(&predict_args(&checkpoints[target], &data, &out)),
            &out.join("viz"),
        );
        let context = format!("predict, run {attempts} (checkpoint {target})");
        let files = split_temps(&out, &is_output, &context);
        check_versions(
            &files,
            &[&versions[0], &versions[1]],
            &mut |_, _| false,
            &context,
        );
        if !killed {
            // A finished run leaves its own outputs; the next runs replace them.
            check_complete(&files, &versions[target], &context);
            target = 1 - target;
        }
    }
    eprintln!(
        "predict: {} kills ({} before any output) over {:?}, {} runs finished first",
        killer.killed, killer.early, killer.spread, killer.finished
    );
}
