//! Checkpoints: the weights of a [`Stsu`] and its resolved [`StsuConfig`], saved together
//! in one directory and loaded back into exactly the same model.
//!
//! ```text
//! DIR/config.json   the StsuConfig (burn Config JSON), every default resolved
//! DIR/model.bpk     the weights (burnpack, burn's native format)
//! ```
//!
//! Each file is written atomically (`scene::write_bytes_atomic`: a temporary file beside
//! it, synced, then renamed over it), so a crash or a failed save leaves the previous file
//! whole. The weights are written first and the config second; a kill between the two
//! renames leaves new weights beside the old config, which [`load`] reports as a mismatch
//! unless the two configs build the same shapes.

use std::fmt;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::{ApplyError, ApplyResult, BurnpackStore, ModuleSnapshot};

use crate::config::{ConfigError, StsuConfig};
use crate::stsu::Stsu;

/// The config's file name in a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// The weights' file name in a checkpoint directory (burnpack).
pub const WEIGHTS_FILE: &str = "model.bpk";

/// At most this many mismatched keys are listed in a message; the rest are counted.
pub const MAX_LISTED: usize = 20;

/// Why a checkpoint cannot be saved or loaded.
#[derive(Debug)]
pub enum CheckpointError {
    /// The checkpoint directory does not exist (or is not a directory).
    MissingDir(PathBuf),
    /// A file of the checkpoint is missing.
    MissingFile(PathBuf),
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// `config.json` is not a valid [`StsuConfig`].
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// The weights do not fit the model that the config builds.
    Mismatch {
        /// The weights file.
        path: PathBuf,
        /// One line per problem: shape mismatches, keys missing from the file, keys the
        /// model does not have.
        problems: Vec<String>,
    },
}

impl fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CheckpointError::MissingDir(p) => {
                write!(f, "checkpoint directory {} does not exist", p.display())
            }
            CheckpointError::MissingFile(p) => {
                write!(f, "checkpoint file {} is missing", p.display())
            }
            CheckpointError::Io { path, message } => write!(f, "{}: {message}", path.display()),
            CheckpointError::Config { path, message } => {
                write!(f, "invalid model config {}: {message}", path.display())
            }
            CheckpointError::Mismatch { path, problems } => {
                write!(
                    f,
                    "the weights in {} do not fit the model of its config ({} problems):",
                    path.display(),
                    problems.len()
                )?;
                f.write_str(&list_problems(problems))
            }
        }
    }
}

impl std::error::Error for CheckpointError {}

/// Saves `model` and `config` into `dir` (created if needed): `dir/model.bpk`, then
/// `dir/config.json`, each atomically.
///
/// `config` should be the one `model` was built from; it is saved with every default
/// resolved, so a later change of a default does not change the loaded model.
///
/// # Errors
/// [`CheckpointError::Io`] naming the file that could not be written (the previous file
/// stays intact), [`CheckpointError::Config`] for a config that does not validate.
pub fn save(dir: &Path, model: &Stsu, config: &StsuConfig) -> Result<(), CheckpointError> {
    save_with(dir, model, config, |path, bytes| {
        scene::write_bytes_atomic(path, bytes).map_err(|e| e.to_string())
    })
}

/// [`save`] with the file writer passed in (the tests simulate a failing write).
fn save_with(
    dir: &Path,
    model: &Stsu,
    config: &StsuConfig,
    write: impl Fn(&Path, &[u8]) -> Result<(), String>,
) -> Result<(), CheckpointError> {
    let config_path = dir.join(CONFIG_FILE);
    config
        .validate()
        .map_err(|e| config_error(&config_path, &e))?;
    let json = burn::config::config_to_json(config);
    write_checkpoint(dir, &config_path, WEIGHTS_FILE, model, &json, write)
}

/// Loads the checkpoint in `dir` onto `device`: builds the model from `dir/config.json`,
/// then loads `dir/model.bpk` into it. Returns the model and its config.
///
/// # Errors
/// [`CheckpointError::MissingDir`] / [`CheckpointError::MissingFile`] naming what is
/// absent, [`CheckpointError::Config`] for an unreadable or invalid config,
/// [`CheckpointError::Mismatch`] listing the keys and shapes when the weights do not fit
/// the config (e.g. weights of another preset).
pub fn load(dir: &Path, device: &Device) -> Result<(Stsu, StsuConfig), CheckpointError> {
    let (config_path, weights_path, text) = checkpoint_files(dir, CONFIG_FILE, WEIGHTS_FILE)?;
    let config = parse_config(&config_path, &text)?;
    let mut model = config.init(device);
    read_weights(&mut model, weights_path)?;
    Ok((model, config))
}

/// Reads and validates a model config file (a checkpoint's `config.json`, or one written
/// by hand in that format).
///
/// # Errors
/// [`CheckpointError::MissingFile`] / [`CheckpointError::Io`] when it cannot be read,
/// [`CheckpointError::Config`] naming the file for an unreadable or invalid config.
pub fn read_config(path: &Path) -> Result<StsuConfig, CheckpointError> {
    let text = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => CheckpointError::MissingFile(path.to_path_buf()),
        _ => CheckpointError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        },
    })?;
    parse_config(path, &text)
}

fn parse_config(path: &Path, text: &[u8]) -> Result<StsuConfig, CheckpointError> {
    StsuConfig::read_stored(text).map_err(|message| CheckpointError::Config {
        path: path.to_path_buf(),
        message,
    })
}

/// Writes a checkpoint into `dir` (created if needed) with `write`: `module`'s weights as
/// burnpack `dir/weights_file`, then `config_json` to `config_path` (inside `dir`); the
/// weights first, so a config never names weights that are not there yet.
pub(crate) fn write_checkpoint<M: ModuleSnapshot>(
    dir: &Path,
    config_path: &Path,
    weights_file: &str,
    module: &M,
    config_json: &str,
    write: impl Fn(&Path, &[u8]) -> Result<(), String>,
) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(|e| CheckpointError::Io {
        path: dir.to_path_buf(),
        message: format!("cannot create the checkpoint directory: {e}"),
    })?;
    let weights_path = dir.join(weights_file);
    let io = |path: &Path, message: String| CheckpointError::Io {
        path: path.to_path_buf(),
        message,
    };
    let mut store = BurnpackStore::from_bytes(None);
    let bytes = module
        .save_into(&mut store)
        .and_then(|()| store.get_bytes())
        .map_err(|e| io(&weights_path, format!("cannot serialise the weights: {e}")))?;
    write(&weights_path, &bytes).map_err(|m| io(&weights_path, m))?;
    write(config_path, config_json.as_bytes()).map_err(|m| io(config_path, m))
}

/// The paths of a checkpoint's config and weights files in `dir` and the config's bytes,
/// once the directory and both files are known to be there.
pub(crate) fn checkpoint_files(
    dir: &Path,
    config_file: &str,
    weights_file: &str,
) -> Result<(PathBuf, PathBuf, Vec<u8>), CheckpointError> {
    if !dir.is_dir() {
        return Err(CheckpointError::MissingDir(dir.to_path_buf()));
    }
    let config_path = dir.join(config_file);
    let weights_path = dir.join(weights_file);
    for p in [&config_path, &weights_path] {
        if !p.is_file() {
            return Err(CheckpointError::MissingFile(p.clone()));
        }
    }
    let text = std::fs::read(&config_path).map_err(|e| CheckpointError::Io {
        path: config_path.clone(),
        message: e.to_string(),
    })?;
    Ok((config_path, weights_path, text))
}

/// Loads the burnpack file `weights_path` into `module` (built from its config); every key
/// and shape must fit ([`CheckpointError::Mismatch`] lists what does not).
pub(crate) fn read_weights<M: ModuleSnapshot>(
    module: &mut M,
    weights_path: PathBuf,
) -> Result<(), CheckpointError> {
    let mut store = BurnpackStore::from_file(&weights_path)
        .auto_extension(false)
        .allow_partial(true)
        .validate(false);
    let result = module
        .load_from(&mut store)
        .map_err(|e| CheckpointError::Io {
            path: weights_path.clone(),
            message: format!("cannot read the weights: {e}"),
        })?;
    let problems = problems(&result, |_| false);
    if !problems.is_empty() {
        return Err(CheckpointError::Mismatch {
            path: weights_path,
            problems,
        });
    }
    Ok(())
}

fn config_error(path: &Path, e: &ConfigError) -> CheckpointError {
    CheckpointError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// One line per problem of `result`: errors (shape and dtype mismatches first), keys of the
/// model absent from the file, keys of the file the model lacks unless `ignore_unused`
/// accepts them.
pub(crate) fn problems(result: &ApplyResult, ignore_unused: impl Fn(&str) -> bool) -> Vec<String> {
    let mut out: Vec<String> = result.errors.iter().map(apply_error).collect();
    out.extend(
        result
            .missing
            .iter()
            .map(|(path, _)| format!("missing from the file: {path}")),
    );
    out.extend(
        result
            .unused
            .iter()
            .filter(|k| !ignore_unused(k))
            .map(|k| format!("not in the model: {k}")),
    );
    out
}

/// One line for an error of burn-store's `apply` (shape and dtype mismatches with the
/// model's and the file's values).
pub(crate) fn apply_error(e: &ApplyError) -> String {
    match e {
        ApplyError::ShapeMismatch {
            path,
            expected,
            found,
        } => format!(
            "shape mismatch {path}: model {:?}, file {:?}",
            expected.as_slice(),
            found.as_slice()
        ),
        ApplyError::DTypeMismatch {
            path,
            expected,
            found,
        } => format!("dtype mismatch {path}: model {expected:?}, file {found:?}"),
        other => other.to_string(),
    }
}

/// The first [`MAX_LISTED`] problems, one per indented line, then how many more there are.
pub(crate) fn list_problems(problems: &[String]) -> String {
    let mut s = String::new();
    for p in problems.iter().take(MAX_LISTED) {
        s.push_str("\n  ");
        s.push_str(p);
    }
    if problems.len() > MAX_LISTED {
        s.push_str(&format!("\n  ... and {} more", problems.len() - MAX_LISTED));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    /// A save whose weights write dies half-way (as a kill would) leaves the previous
    /// checkpoint loadable and unchanged, and no stray file behind.
    #[test]
    fn failed_save_keeps_the_old_checkpoint() {
        let dir = tempfile::tempdir().expect("temp dir");
        let dev = Device::flex();
        let cfg = StsuConfig::tiny();
        dev.seed(1);
        let old = cfg.init(&dev);
        save(dir.path(), &old, &cfg).expect("first save");
        let before: Vec<u8> = std::fs::read(dir.path().join(WEIGHTS_FILE)).expect("weights");
        let config_before = std::fs::read(dir.path().join(CONFIG_FILE)).expect("config");

        dev.seed(2);
        let new = cfg.init(&dev);
        let err = save_with(dir.path(), &new, &cfg, |path, bytes| {
            scene::write_atomic(path, |w| {
                w.write_all(&bytes[..bytes.len() / 2])?;
                Err(std::io::Error::other("simulated kill half-way"))
            })
            .map_err(|e| e.to_string())
        })
        .expect_err("the write fails");
        assert!(err.to_string().contains("simulated kill"), "{err}");
        assert!(err.to_string().contains(WEIGHTS_FILE), "{err}");

        assert_eq!(
            std::fs::read(dir.path().join(WEIGHTS_FILE)).expect("weights"),
            before
        );
        assert_eq!(
            std::fs::read(dir.path().join(CONFIG_FILE)).expect("config"),
            config_before
        );
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, [CONFIG_FILE, WEIGHTS_FILE]);
        load(dir.path(), &dev).expect("the old checkpoint still loads");
    }

    #[test]
    fn long_lists_are_cut() {
        let problems: Vec<String> = (0..25).map(|i| format!("p{i}")).collect();
        let s = list_problems(&problems);
        assert_eq!(s.lines().count(), 1 + MAX_LISTED + 1);
        assert!(s.ends_with("... and 5 more"), "{s}");
        assert!(!s.contains("p20"));
    }
}
