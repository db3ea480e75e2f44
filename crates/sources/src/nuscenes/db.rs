//! [`NuScenes`]: the tables of one `DATAROOT/v1.0-*` folder, read with streaming serde,
//! indexed by token and checked: every link that the ground truth follows points to a
//! record that exists, or opening fails with an error naming the table file, the record
//! and the field.
//!
//! Only what the front-camera ground truth needs is kept in memory: key-frame
//! `sample_data` of the `CAM_FRONT` and `LIDAR_TOP` channels and the ego poses they use
//! (`sample_data.json` and `ego_pose.json` are the two big tables of a release, one record
//! per sensor reading); the other tables are kept whole.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use serde::de::{DeserializeOwned, DeserializeSeed, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer};

use super::tables::{
    CalibratedSensorRecord, CategoryRecord, EgoPoseRecord, InstanceRecord, LogRecord, Record,
    SampleAnnotationRecord, SampleDataRecord, SampleRecord, SceneRecord, SensorRecord, table_file,
};
use dataset::DataError;

/// The front camera's channel.
pub const CAM_FRONT: &str = "CAM_FRONT";
/// The roof lidar's channel.
pub const LIDAR_TOP: &str = "LIDAR_TOP";

/// An error about a file, without a line (shared with the other sources).
pub(crate) use dataset::invalid;

/// The records of one table, indexed by token.
#[derive(Debug)]
pub struct Table<T> {
    file: PathBuf,
    records: Vec<T>,
    index: HashMap<String, usize>,
}

impl<T: Record> Table<T> {
    fn new(file: PathBuf, records: Vec<T>) -> Result<Self, DataError> {
        let mut index = HashMap::with_capacity(records.len());
        for (i, r) in records.iter().enumerate() {
            if let Some(first) = index.insert(r.token().to_owned(), i) {
                return Err(invalid(
                    &file,
                    "token",
                    format!(
                        "records {first} and {i} (0-based) share the token {:?}; tokens must be unique",
                        r.token()
                    ),
                ));
            }
        }
        Ok(Table {
            file,
            records,
            index,
        })
    }

    /// The table file.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// The record with this token.
    pub fn get(&self, token: &str) -> Option<&T> {
        self.index.get(token).map(|&i| &self.records[i])
    }

    /// The records in file order.
    pub fn records(&self) -> &[T] {
        &self.records
    }

    /// Number of records kept.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether no record was kept.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// The record `token` points to through `field` of the record `from` of the table file
    /// `from_file`; an error naming all of them when it does not exist.
    pub fn follow(
        &self,
        token: &str,
        from_file: &Path,
        from: &str,
        field: &str,
    ) -> Result<&T, DataError> {
        self.get(token).ok_or_else(|| {
            invalid(
                from_file,
                field,
                format!(
                    "the record with token {from:?} points to {token:?}, which is not a token of {}",
                    self.file.display()
                ),
            )
        })
    }
}

/// Deserialises a JSON array, keeping the elements `keep` accepts (one element in memory at
/// a time besides those kept).
struct FilteredSeq<'f, T, F> {
    keep: &'f F,
    _t: PhantomData<T>,
}

impl<'de, T: Deserialize<'de>, F: Fn(&T) -> bool> DeserializeSeed<'de> for FilteredSeq<'_, T, F> {
    type Value = Vec<T>;

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Vec<T>, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de, T: Deserialize<'de>, F: Fn(&T) -> bool> Visitor<'de> for FilteredSeq<'_, T, F> {
    type Value = Vec<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON array of records")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
        let mut out = Vec::new();
        while let Some(r) = seq.next_element::<T>()? {
            if (self.keep)(&r) {
                out.push(r);
            }
        }
        Ok(out)
    }
}

/// Reads `dir/<table>.json` (a JSON array of records), keeping those `keep` accepts.
pub(crate) fn read_table<T, F>(dir: &Path, keep: F) -> Result<Table<T>, DataError>
where
    T: Record + DeserializeOwned,
    F: Fn(&T) -> bool,
{
    let path = dir.join(table_file(T::TABLE));
    let records = scene::json::seed_from_file(&path, || FilteredSeq {
        keep: &keep,
        _t: PhantomData,
    })
    .map_err(|error| DataError::Read {
        path: path.clone(),
        error,
    })?
    .map_err(|e| json_error(&path, e))?;
    Table::new(path, records)
}

/// A JSON error of a file, with its line and column and the record and field there
/// (`[3].timestamp`).
pub(crate) fn json_error(path: &Path, e: scene::JsonError) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        line: (e.line > 0).then_some(e.line),
        column: (e.column > 0).then_some(e.column),
        field: e.field,
        message: e.message,
    }
}

/// The key frames of one sample that the ground truth uses.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct KeyFrames {
    /// The `CAM_FRONT` key-frame `sample_data` token.
    pub camera: Option<String>,
    /// The `LIDAR_TOP` key-frame `sample_data` token.
    pub lidar: Option<String>,
}

/// The tables of one nuScenes release folder (see the [module docs](self)).
#[derive(Debug)]
pub struct NuScenes {
    root: PathBuf,
    version: String,
    /// `scene.json`.
    pub scene: Table<SceneRecord>,
    /// `sample.json`.
    pub sample: Table<SampleRecord>,
    /// `sample_data.json`: key frames of `CAM_FRONT` and `LIDAR_TOP` only.
    pub sample_data: Table<SampleDataRecord>,
    /// `calibrated_sensor.json`.
    pub calibrated_sensor: Table<CalibratedSensorRecord>,
    /// `sensor.json`.
    pub sensor: Table<SensorRecord>,
    /// `ego_pose.json`: the poses of the kept `sample_data` only.
    pub ego_pose: Table<EgoPoseRecord>,
    /// `sample_annotation.json`.
    pub sample_annotation: Table<SampleAnnotationRecord>,
    /// `instance.json`.
    pub instance: Table<InstanceRecord>,
    /// `category.json`.
    pub category: Table<CategoryRecord>,
    /// `log.json`.
    pub log: Table<LogRecord>,
    key_frames: HashMap<String, KeyFrames>,
    annotations: HashMap<String, Vec<usize>>,
    sample_order: Vec<String>,
}

/// The release folder under `dataroot`: `dataroot/<version>` when given, else the one
/// `v1.0-*` folder there.
pub(crate) fn version_dir(dataroot: &Path, version: Option<&str>) -> Result<PathBuf, DataError> {
    if let Some(v) = version {
        let dir = dataroot.join(v);
        if !dir.is_dir() {
            return Err(invalid(
                &dir,
                "",
                format!("expected the nuScenes table folder {v}/ under the data root"),
            ));
        }
        return Ok(dir);
    }
    let entries = std::fs::read_dir(dataroot).map_err(|error| DataError::Read {
        path: dataroot.to_path_buf(),
        error,
    })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("v1.0-"))
        })
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(invalid(
            dataroot,
            "",
            "expected a nuScenes table folder v1.0-*/ (e.g. v1.0-trainval) here, found none",
        )),
        _ => Err(invalid(
            dataroot,
            "",
            format!(
                "several nuScenes table folders ({}); choose one with --version",
                found
                    .iter()
                    .filter_map(|p| p.file_name().and_then(|n| n.to_str()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

impl NuScenes {
    /// Reads and checks the tables of `dataroot/<version>` (`version` `None`: the one
    /// `v1.0-*` folder there).
    ///
    /// # Errors
    /// A missing or unreadable table file, a JSON error (with its line and column),
    /// duplicate tokens, or a record pointing to a token that its table does not have (the
    /// error names the referring table file, the record's token and the field).
    pub fn open(dataroot: &Path, version: Option<&str>) -> Result<NuScenes, DataError> {
        let dir = version_dir(dataroot, version)?;
        let version = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_owned();
        let sensor = read_table::<SensorRecord, _>(&dir, |_| true)?;
        let calibrated_sensor = read_table::<CalibratedSensorRecord, _>(&dir, |_| true)?;
        for cs in calibrated_sensor.records() {
            sensor.follow(
                &cs.sensor_token,
                calibrated_sensor.file(),
                &cs.token,
                "sensor_token",
            )?;
        }
        // The calibrations of the channels we keep.
        let wanted: HashSet<&str> = calibrated_sensor
            .records()
            .iter()
            .filter(|cs| {
                sensor
                    .get(&cs.sensor_token)
                    .is_some_and(|s| s.channel == CAM_FRONT || s.channel == LIDAR_TOP)
            })
            .map(|cs| cs.token.as_str())
            .collect();
        let sample_data = read_table::<SampleDataRecord, _>(&dir, |sd| {
            sd.is_key_frame && wanted.contains(sd.calibrated_sensor_token.as_str())
        })?;
        let poses: HashSet<String> = sample_data
            .records()
            .iter()
            .map(|sd| sd.ego_pose_token.clone())
            .collect();
        let ego_pose = read_table::<EgoPoseRecord, _>(&dir, |p| poses.contains(&p.token))?;
        let log = read_table::<LogRecord, _>(&dir, |_| true)?;
        let scene = read_table::<SceneRecord, _>(&dir, |_| true)?;
        let sample = read_table::<SampleRecord, _>(&dir, |_| true)?;
        let category = read_table::<CategoryRecord, _>(&dir, |_| true)?;
        let instance = read_table::<InstanceRecord, _>(&dir, |_| true)?;
        let sample_annotation = read_table::<SampleAnnotationRecord, _>(&dir, |_| true)?;

        for s in scene.records() {
            log.follow(&s.log_token, scene.file(), &s.token, "log_token")?;
            sample.follow(
                &s.first_sample_token,
                scene.file(),
                &s.token,
                "first_sample_token",
            )?;
        }
        for s in sample.records() {
            scene.follow(&s.scene_token, sample.file(), &s.token, "scene_token")?;
            if !s.next.is_empty() {
                sample.follow(&s.next, sample.file(), &s.token, "next")?;
            }
        }
        let mut key_frames: HashMap<String, KeyFrames> = HashMap::new();
        for sd in sample_data.records() {
            let file = sample_data.file();
            sample.follow(&sd.sample_token, file, &sd.token, "sample_token")?;
            ego_pose.follow(&sd.ego_pose_token, file, &sd.token, "ego_pose_token")?;
            let cs = calibrated_sensor.follow(
                &sd.calibrated_sensor_token,
                file,
                &sd.token,
                "calibrated_sensor_token",
            )?;
            let channel = sensor
                .follow(
                    &cs.sensor_token,
                    calibrated_sensor.file(),
                    &cs.token,
                    "sensor_token",
                )?
                .channel
                .as_str();
            let kf = key_frames.entry(sd.sample_token.clone()).or_default();
            let slot = if channel == CAM_FRONT {
                &mut kf.camera
            } else {
                &mut kf.lidar
            };
            if let Some(other) = slot {
                return Err(invalid(
                    file,
                    "sample_token",
                    format!(
                        "records {other:?} and {:?} are both the {channel} key frame of sample {:?}",
                        sd.token, sd.sample_token
                    ),
                ));
            }
            *slot = Some(sd.token.clone());
        }
        for i in instance.records() {
            category.follow(
                &i.category_token,
                instance.file(),
                &i.token,
                "category_token",
            )?;
        }
        let mut annotations: HashMap<String, Vec<usize>> = HashMap::new();
        for (k, a) in sample_annotation.records().iter().enumerate() {
            let file = sample_annotation.file();
            sample.follow(&a.sample_token, file, &a.token, "sample_token")?;
            instance.follow(&a.instance_token, file, &a.token, "instance_token")?;
            annotations
                .entry(a.sample_token.clone())
                .or_default()
                .push(k);
        }
        let sample_order = order_samples(&scene, &sample)?;
        Ok(NuScenes {
            root: dataroot.to_path_buf(),
            version,
            scene,
            sample,
            sample_data,
            calibrated_sensor,
            sensor,
            ego_pose,
            sample_annotation,
            instance,
            category,
            log,
            key_frames,
            annotations,
            sample_order,
        })
    }

    /// The data root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The release folder's name, e.g. `v1.0-trainval`.
    pub fn version(&self) -> &str {
        &self.version
    }

    /// Every sample token: scenes in file order, each scene's samples from its first along
    /// `next`, then any sample no scene chain reaches (in file order).
    pub fn sample_tokens(&self) -> &[String] {
        &self.sample_order
    }

    /// The `CAM_FRONT` and `LIDAR_TOP` key frames of a sample.
    pub fn key_frames(&self, sample: &str) -> KeyFrames {
        self.key_frames.get(sample).cloned().unwrap_or_default()
    }

    /// The annotations of a sample, in file order.
    pub fn annotations(&self, sample: &str) -> impl Iterator<Item = &SampleAnnotationRecord> {
        self.annotations
            .get(sample)
            .into_iter()
            .flatten()
            .map(|&k| &self.sample_annotation.records()[k])
    }

    /// The category name of an annotation (`vehicle.car`, ...); links were checked at open.
    pub fn category_name(&self, annotation: &SampleAnnotationRecord) -> Option<&str> {
        let inst = self.instance.get(&annotation.instance_token)?;
        Some(self.category.get(&inst.category_token)?.name.as_str())
    }
}

/// Samples in scene order (see [`NuScenes::sample_tokens`]).
fn order_samples(
    scene: &Table<SceneRecord>,
    sample: &Table<SampleRecord>,
) -> Result<Vec<String>, DataError> {
    let mut seen: HashSet<&str> = HashSet::with_capacity(sample.len());
    let mut order = Vec::with_capacity(sample.len());
    for s in scene.records() {
        let mut token = s.first_sample_token.as_str();
        while !token.is_empty() {
            let Some(rec) = sample.get(token) else { break };
            if !seen.insert(token) {
                return Err(invalid(
                    sample.file(),
                    "next",
                    format!(
                        "the samples of scene {:?} ({}) form a cycle at {token:?}",
                        s.token, s.name
                    ),
                ));
            }
            order.push(token.to_owned());
            token = rec.next.as_str();
        }
    }
    for r in sample.records() {
        if !seen.contains(r.token.as_str()) {
            order.push(r.token.clone());
        }
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).expect("write");
    }

    #[test]
    fn a_filtered_table_keeps_only_accepted_records_and_names_json_errors() {
        let tmp = tempfile::tempdir().expect("tmp");
        write(
            tmp.path(),
            "sensor.json",
            r#"[{"token": "a", "channel": "CAM_FRONT", "modality": "camera"},
                {"token": "b", "channel": "LIDAR_TOP", "modality": "lidar"}]"#,
        );
        let t = read_table::<SensorRecord, _>(tmp.path(), |s| s.modality == "lidar").expect("read");
        assert_eq!(t.len(), 1);
        assert!(t.get("b").is_some() && t.get("a").is_none());

        write(
            tmp.path(),
            "sensor.json",
            "[{\"token\": \"a\", \"channel\": \"CAM_FRONT\",\n \"modality\": 3}]",
        );
        let e = read_table::<SensorRecord, _>(tmp.path(), |_| true).expect_err("bad type");
        let text = e.to_string();
        assert!(text.contains("sensor.json:2:"), "{text}");
        assert!(text.contains("invalid type"), "{text}");

        write(
            tmp.path(),
            "sensor.json",
            r#"[{"token": "a", "channel": "X", "modality": "camera"},
                {"token": "a", "channel": "Y", "modality": "camera"}]"#,
        );
        let e = read_table::<SensorRecord, _>(tmp.path(), |_| true).expect_err("duplicate");
        assert!(e.to_string().contains("share the token \"a\""), "{e}");
    }
}
