//! The run directory: the resolved config, the log, and the `last` / `best` checkpoints,
//! every file written atomically and every checkpoint replaced as a whole.
//!
//! ```text
//! RUN/train.json        the resolved TrainConfig (TrainConfig::load reads it back)
//! RUN/log.jsonl         one JSON object per line: every step, every evaluation
//! RUN/last/             config.json + model.bpk (model::checkpoint), optimizer.bpk, state.json
//! RUN/best/             config.json + model.bpk, state.json (the best M-F so far)
//! ```
//!
//! A checkpoint directory is written whole into `RUN/.NAME.tmp`, then swapped in:
//! `NAME -> .NAME.old`, `.NAME.tmp -> NAME`, `.NAME.old` removed. Killed at any moment,
//! the run keeps a complete checkpoint: `NAME`, or `.NAME.old` if the kill fell between
//! the two renames ([`RunDir::open`] renames it back). The log lives in memory and is
//! rewritten atomically ([`RunDir::flush_log`]); on resume the lines of steps after the
//! checkpoint are dropped, so the log always matches the weights.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use model::{Stsu, StsuConfig};
use serde::{Deserialize, Serialize};

/// The resolved config's file name.
pub const CONFIG_FILE: &str = "train.json";
/// The log's file name.
pub const LOG_FILE: &str = "log.jsonl";
/// The optimizer state's file name inside `last`.
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// The training state's file name inside a checkpoint.
pub const STATE_FILE: &str = "state.json";
/// The latest checkpoint.
pub const LAST: &str = "last";
/// The checkpoint with the best validation M-F.
pub const BEST: &str = "best";

/// Why the run directory cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A file or directory cannot be read or written.
    #[error("{}: {message}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A fresh run into a directory that already holds one.
    #[error(
        "{}: already holds a training run ({} exists); pass --resume to continue it or choose another --out",
        dir.display(), what
    )]
    Exists {
        /// The run directory.
        dir: PathBuf,
        /// The file found.
        what: &'static str,
    },
    /// `--resume` without a checkpoint.
    #[error("{}: nothing to resume: {} is missing", dir.display(), missing.display())]
    NothingToResume {
        /// The run directory.
        dir: PathBuf,
        /// What is missing.
        missing: PathBuf,
    },
    /// A file of a checkpoint is malformed.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The model part of a checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] model::checkpoint::CheckpointError),
}

/// What a checkpoint remembers besides the weights (`Default`: a fresh run's, at step 0).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// Steps done (the next step to run).
    pub step: u64,
    /// The best validation M-F so far and its step.
    pub best: Option<(f64, u64)>,
    /// Samples seen.
    pub samples_seen: u64,
}

/// A run directory.
#[derive(Clone, Debug)]
pub struct RunDir {
    /// The directory.
    pub dir: PathBuf,
    log: Vec<String>,
}

fn io(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl RunDir {
    /// Opens `dir` for a fresh run (`resume` false: `dir` must not hold a run; it is created
    /// if needed) or to resume one (`resume` true: `dir/last` must exist). Recovers a
    /// checkpoint left half-swapped by a kill, and removes what a kill left of a replaced one.
    ///
    /// # Errors
    /// [`RunError::Exists`], [`RunError::NothingToResume`], [`RunError::Io`].
    pub fn open(dir: &Path, resume: bool) -> Result<Self, RunError> {
        for name in [LAST, BEST] {
            let (cur, old) = (dir.join(name), dir.join(format!(".{name}.old")));
            if !cur.exists() && old.is_dir() {
                std::fs::rename(&old, &cur).map_err(|e| io(&old, e))?;
            } else if old.is_dir() {
                // Killed while removing the previous checkpoint after a finished swap: the
                // current one is complete, the rest of the old one is garbage (a resumed run
                // with no step left would otherwise keep it).
                std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
            }
        }
        if resume {
            let last = dir.join(LAST);
            if !last.is_dir() {
                return Err(RunError::NothingToResume {
                    dir: dir.to_path_buf(),
                    missing: last,
                });
            }
        } else {
            for (name, what) in [
                (CONFIG_FILE, CONFIG_FILE),
                (LAST, LAST),
                (LOG_FILE, LOG_FILE),
            ] {
                if dir.join(name).exists() {
                    return Err(RunError::Exists {
                        dir: dir.to_path_buf(),
                        what,
                    });
                }
            }
            std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        }
        Ok(RunDir {
            dir: dir.to_path_buf(),
            log: Vec::new(),
        })
    }

    /// The path of `name` in the run.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes the resolved config (`train.json`).
    ///
    /// # Errors
    /// [`RunError::Io`].
    pub fn save_config(&self, json: &str) -> Result<(), RunError> {
        let p = self.path(CONFIG_FILE);
        scene::write_bytes_atomic(&p, json.as_bytes()).map_err(|e| io(&p, e))
    }

    /// Reads the existing log, keeping what the checkpoint of `step` had done: the lines of
    /// the steps before `step` and the evaluations up to `step` included (an evaluation is
    /// logged with the number of steps done, before the checkpoint of that step is saved).
    /// A resumed run redoes the rest; a torn last line is dropped.
    ///
    /// # Errors
    /// [`RunError::Io`] for an unreadable log.
    pub fn load_log(&mut self, step: u64) -> Result<(), RunError> {
        let p = self.path(LOG_FILE);
        if !p.exists() {
            return Ok(());
        }
        let text = std::fs::read_to_string(&p).map_err(|e| io(&p, e))?;
        self.log = text
            .lines()
            .filter(|l| {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(l) else {
                    return false;
                };
                let is_step = matches!(
                    v.get("kind").and_then(serde_json::Value::as_str),
                    Some("step" | "refine_step")
                );
                v.get("step")
                    .and_then(serde_json::Value::as_u64)
                    .is_some_and(|s| s < step || (s == step && !is_step))
            })
            .map(str::to_owned)
            .collect();
        Ok(())
    }

    /// Adds a line to the log (written by the next [`RunDir::flush_log`]).
    pub fn log(&mut self, line: String) {
        self.log.push(line);
    }

    /// Rewrites `log.jsonl` atomically with every line so far.
    ///
    /// # Errors
    /// [`RunError::Io`].
    pub fn flush_log(&self) -> Result<(), RunError> {
        let p = self.path(LOG_FILE);
        let mut text = self.log.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        scene::write_bytes_atomic(&p, text.as_bytes()).map_err(|e| io(&p, e))
    }

    /// Saves a checkpoint `name` (`last` or `best`): the model, the optimizer state when
    /// given, and `state`; swapped in as a whole (see the module doc).
    ///
    /// # Errors
    /// [`RunError`] naming the file that failed; the previous checkpoint stays.
    pub fn save_checkpoint(
        &self,
        name: &str,
        model: &Stsu,
        config: &StsuConfig,
        optimizer: Option<&ModuleOptimizer>,
        state: &TrainState,
    ) -> Result<(), RunError> {
        // burn keeps a batch norm's latest running-statistics update pending per thread
        // until the next read, and a record reads the value without merging it: `valid()`
        // merges it, so the checkpoint holds the statistics of this step, not the one before
        // (without this a resumed run drifted from an uninterrupted one).
        let _ = model.valid();
        let write = |dir: &Path| model::checkpoint::save(dir, model, config).map_err(Into::into);
        self.save_checkpoint_with(name, write, optimizer, state)
    }

    /// [`RunDir::save_checkpoint`] of any network: `write` saves the network's files into
    /// the directory it is given (the checkpoint being assembled), then the optimizer state
    /// and `state` join them and the whole is swapped in.
    ///
    /// # Errors
    /// [`RunError`] naming the file that failed; the previous checkpoint stays.
    pub fn save_checkpoint_with(
        &self,
        name: &str,
        write: impl FnOnce(&Path) -> Result<(), RunError>,
        optimizer: Option<&ModuleOptimizer>,
        state: &TrainState,
    ) -> Result<(), RunError> {
        let tmp = self.path(&format!(".{name}.tmp"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
        }
        write(&tmp)?;
        if let Some(optim) = optimizer {
            let p = tmp.join(OPTIMIZER_FILE);
            let bytes = optim.into_bytes().map_err(|e| io(&p, e))?;
            scene::write_bytes_atomic(&p, &bytes).map_err(|e| io(&p, e))?;
        }
        let p = tmp.join(STATE_FILE);
        let json = serde_json::to_string_pretty(state).map_err(|e| io(&p, e))?;
        scene::write_bytes_atomic(&p, json.as_bytes()).map_err(|e| io(&p, e))?;
        let (cur, old) = (self.path(name), self.path(&format!(".{name}.old")));
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        if cur.exists() {
            std::fs::rename(&cur, &old).map_err(|e| io(&cur, e))?;
        }
        std::fs::rename(&tmp, &cur).map_err(|e| io(&tmp, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        sync_dir(&self.dir);
        Ok(())
    }

    /// Reads the state of checkpoint `name`.
    ///
    /// # Errors
    /// [`RunError::Io`] / [`RunError::Invalid`] naming the file.
    pub fn load_state(&self, name: &str) -> Result<TrainState, RunError> {
        let p = self.path(name).join(STATE_FILE);
        let text = std::fs::read_to_string(&p).map_err(|e| io(&p, e))?;
        scene::json::from_str(&text).map_err(|e| RunError::Invalid {
            path: p,
            message: e.to_string(),
        })
    }

    /// What resuming from `last` takes besides the network: its state, its optimizer state
    /// loaded into `optimizer`, and the log up to its step ([`RunDir::load_log`]).
    ///
    /// # Errors
    /// [`RunError::Io`] / [`RunError::Invalid`] naming the file.
    pub fn resume_last(
        &mut self,
        optimizer: ModuleOptimizer,
    ) -> Result<(TrainState, ModuleOptimizer), RunError> {
        let state = self.load_state(LAST)?;
        let optimizer = self.load_optimizer(optimizer)?;
        self.load_log(state.step)?;
        Ok((state, optimizer))
    }

    /// Loads the optimizer state of `last` into `optimizer`.
    ///
    /// # Errors
    /// [`RunError::Io`] / [`RunError::Invalid`] naming the file.
    pub fn load_optimizer(&self, optimizer: ModuleOptimizer) -> Result<ModuleOptimizer, RunError> {
        let p = self.path(LAST).join(OPTIMIZER_FILE);
        let bytes = std::fs::read(&p).map_err(|e| io(&p, e))?;
        optimizer
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| RunError::Invalid {
                path: p,
                message: e.to_string(),
            })
    }
}

/// Whether `dir` holds a checkpoint to resume from: `last`, or `.last.old` where a kill fell
/// between the two renames of a swap ([`RunDir::open`] renames it back).
pub fn has_last_checkpoint(dir: &Path) -> bool {
    dir.join(LAST).is_dir() || dir.join(format!(".{LAST}.old")).is_dir()
}

/// Makes the renames durable (best effort: not every platform can open a directory).
fn sync_dir(dir: &Path) {
    if let Ok(f) = std::fs::File::open(dir) {
        let _ = f.sync_all();
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn open_removes_the_remains_of_a_replaced_checkpoint() {
        let tmp = tempfile::tempdir().expect("tmp");
        let (last, old) = (
            tmp.path().join(LAST),
            tmp.path().join(format!(".{LAST}.old")),
        );
        std::fs::create_dir_all(&last).expect("last");
        std::fs::write(last.join(STATE_FILE), "{}").expect("state");
        // A kill fell while the swap removed the previous checkpoint: part of it is left.
        std::fs::create_dir_all(&old).expect("old");
        std::fs::write(old.join(STATE_FILE), "{}").expect("old state");
        RunDir::open(tmp.path(), true).expect("opens");
        assert!(!old.exists(), "the remains are removed");
        assert!(
            last.join(STATE_FILE).is_file(),
            "the current checkpoint stays"
        );
    }

    use super::*;

    #[test]
    fn fresh_run_refuses_an_existing_run_and_resume_needs_last() {
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path().join("run");
        let r = RunDir::open(&dir, false).expect("fresh");
        r.save_config("{}").expect("config");
        let e = RunDir::open(&dir, false).expect_err("exists");
        assert!(e.to_string().contains("--resume"), "{e}");
        let e = RunDir::open(&dir, true).expect_err("no last");
        assert!(e.to_string().contains("nothing to resume"), "{e}");
    }

    #[test]
    fn log_keeps_only_steps_before_the_checkpoint() {
        let tmp = tempfile::tempdir().expect("tmp");
        let mut r = RunDir::open(tmp.path(), false).expect("fresh");
        for s in 0..5 {
            r.log(format!("{{\"kind\":\"step\",\"step\":{s}}}"));
        }
        r.flush_log().expect("flush");
        // a torn line, as a kill during a non-atomic append would leave
        let p = r.path(LOG_FILE);
        let mut text = std::fs::read_to_string(&p).expect("read");
        text.push_str("{\"kind\":\"st");
        std::fs::write(&p, text).expect("write");
        let mut r2 = r.clone();
        r2.load_log(3).expect("load");
        r2.flush_log().expect("flush");
        let lines = std::fs::read_to_string(&p).expect("read");
        assert_eq!(lines.lines().count(), 3);
        assert!(lines.ends_with("{\"kind\":\"step\",\"step\":2}\n"));
    }

    /// Regression (found by crates/cli/tests/kill.rs): a run resumed from the checkpoint of
    /// step 3 dropped the evaluation logged at step 3, which that checkpoint had done.
    #[test]
    fn log_keeps_the_evaluation_of_the_checkpoint_step() {
        let tmp = tempfile::tempdir().expect("tmp");
        let mut r = RunDir::open(tmp.path(), false).expect("fresh");
        for s in 0..5 {
            r.log(format!("{{\"kind\":\"step\",\"step\":{s}}}"));
            if s % 3 == 2 {
                r.log(format!("{{\"kind\":\"eval\",\"step\":{}}}", s + 1));
            }
        }
        r.flush_log().expect("flush");
        let mut r2 = r.clone();
        r2.load_log(3).expect("load");
        r2.flush_log().expect("flush");
        let lines = std::fs::read_to_string(r.path(LOG_FILE)).expect("read");
        assert_eq!(lines.lines().count(), 4, "{lines}");
        assert!(
            lines.ends_with("{\"kind\":\"eval\",\"step\":3}\n"),
            "{lines}"
        );
    }

    #[test]
    fn a_checkpoint_left_half_swapped_is_recovered() {
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path();
        std::fs::create_dir_all(dir.join(".last.old")).expect("mkdir");
        std::fs::write(dir.join(".last.old").join(STATE_FILE), "{}").expect("write");
        RunDir::open(dir, true).expect("recovered");
        assert!(dir.join(LAST).join(STATE_FILE).is_file());
    }
}
