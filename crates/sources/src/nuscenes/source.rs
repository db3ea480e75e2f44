//! [`NuScenesSource`]: the samples of a nuScenes release as the `prepare` driver's
//! [`PrepareSource`]: one sample per key frame with a `CAM_FRONT` image, its ground truth
//! by docs/protocol.md §4 ([`super::gt`]).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use geom::{Parametrisation, Pinhole, Roi};
use nalgebra::Isometry3;
use scene::ClassList;

use super::db::{NuScenes, invalid};
use super::gt::{
    CATEGORY_CLASSES, View, isometry, lidar_to_camera, parse_lidar_bin, pitch_roll,
    sample_ground_truth,
};
use super::lanes::{LaneMap, MapIssues, map_file};
use super::split::pon_split;
use super::tables::{CalibratedSensorRecord, Record, SampleDataRecord};
use crate::prepare::{PrepareSource, PreparedSample, SampleOutcome};
use dataset::groundtruth::{MIN_VISIBLE_CELLS, NEAR_DISTANCE};
use dataset::{DataError, DatasetMeta, GeneratorMeta, GlobalPose};

/// Version of the nuScenes ground truth's rules (recorded in `dataset.json`).
pub const NUSCENES_GT_VERSION: u32 = 1;
/// Skip reason: the sample has no `CAM_FRONT` key frame.
pub const SKIP_NO_CAMERA: &str = "no CAM_FRONT key frame";
/// Skip reason: the lidar sweep file does not hold whole points.
pub const SKIP_LIDAR_CORRUPT: &str = "LIDAR_TOP sweep file is corrupt";
/// Skip reason: the camera's x–z plane is vertical in the map (no BEV transform).
pub const SKIP_DEGENERATE_CAMERA: &str = "camera pose gives no bird's-eye view of the map plane";

/// How the nuScenes ground truth is made.
#[derive(Clone, Debug, PartialEq)]
pub struct NuScenesOptions {
    /// The BEV region of interest and grid.
    pub roi: Roi,
    /// The object classes of the dataset (default: the paper's six; the reference code's
    /// eight are [`ClassList::nuscenes_reference`]).
    pub classes: ClassList,
    /// The parametrisation of the Bezier fits.
    pub fit: Parametrisation,
    /// Use the `LIDAR_TOP` sweep for the occlusion mask when its file is there.
    pub lidar_occlusion: bool,
}

impl Default for NuScenesOptions {
    fn default() -> Self {
        NuScenesOptions {
            roi: Roi::default(),
            classes: ClassList::paper(),
            fit: Parametrisation::ChordLength,
            lidar_occlusion: true,
        }
    }
}

/// A nuScenes release and its map expansion, ready to prepare samples (see the
/// [module docs](self)).
#[derive(Debug)]
pub struct NuScenesSource {
    db: NuScenes,
    maps: HashMap<String, LaneMap>,
    options: NuScenesOptions,
}

impl NuScenesSource {
    /// Reads the tables of `dataroot/<version>` (`None`: the one `v1.0-*` folder) and the
    /// map expansion of every location its logs use.
    ///
    /// # Errors
    /// Those of [`NuScenes::open`] and [`LaneMap::open`] (a missing map file names the
    /// file and the log that needs it).
    pub fn open(
        dataroot: &Path,
        version: Option<&str>,
        options: NuScenesOptions,
    ) -> Result<NuScenesSource, DataError> {
        let db = NuScenes::open(dataroot, version)?;
        let mut maps = HashMap::new();
        for log in db.log.records() {
            if maps.contains_key(&log.location) {
                continue;
            }
            let path = dataroot.join(map_file(&log.location));
            if !path.is_file() {
                return Err(invalid(
                    &path,
                    "",
                    format!(
                        "the map expansion of location {:?} (used by log {:?}) is missing: \
                         download the nuScenes map expansion (v1.3 or later) into maps/expansion/",
                        log.location, log.token
                    ),
                ));
            }
            maps.insert(log.location.clone(), LaneMap::open(&path)?);
        }
        Ok(NuScenesSource { db, maps, options })
    }

    /// The tables.
    pub fn tables(&self) -> &NuScenes {
        &self.db
    }

    /// The options.
    pub fn options(&self) -> &NuScenesOptions {
        &self.options
    }

    /// The loaded maps by location.
    pub fn maps(&self) -> &HashMap<String, LaneMap> {
        &self.maps
    }

    /// What each map's loading worked around, by location (sorted).
    pub fn map_issues(&self) -> Vec<(&str, &MapIssues)> {
        let mut v: Vec<(&str, &MapIssues)> = self
            .maps
            .iter()
            .map(|(k, m)| (k.as_str(), &m.issues))
            .collect();
        v.sort_by(|a, b| a.0.cmp(b.0));
        v
    }

    fn pose_of(&self, sd: &SampleDataRecord) -> Result<Isometry3<f64>, DataError> {
        let file = self.db.sample_data.file();
        let cs = self.db.calibrated_sensor.follow(
            &sd.calibrated_sensor_token,
            file,
            &sd.token,
            "calibrated_sensor_token",
        )?;
        let pose =
            self.db
                .ego_pose
                .follow(&sd.ego_pose_token, file, &sd.token, "ego_pose_token")?;
        let ego_from_sensor = sensor_pose(cs, self.db.calibrated_sensor.file())?;
        let global_from_ego = isometry(pose.translation, pose.rotation).ok_or_else(|| {
            invalid(
                self.db.ego_pose.file(),
                "rotation",
                format!(
                    "record {:?}: expected a finite translation and a non-zero quaternion [w, x, y, z], found {:?} / {:?}",
                    pose.token, pose.translation, pose.rotation
                ),
            )
        })?;
        Ok(global_from_ego * ego_from_sensor)
    }

    /// The lidar points of a sample in the camera frame, `Ok(None)` without a sweep file.
    fn lidar_points(
        &self,
        lidar: Option<&str>,
        camera_to_global: &Isometry3<f64>,
    ) -> Result<LidarPoints, DataError> {
        let Some(token) = lidar.filter(|_| self.options.lidar_occlusion) else {
            return Ok(Ok(None));
        };
        let sd = self
            .db
            .sample_data
            .follow(token, self.db.sample_data.file(), token, "token")?;
        let path = self.db.root().join(&sd.filename);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Ok(None)),
            Err(_) => return Ok(Err(SKIP_LIDAR_CORRUPT)),
        };
        let Ok(points) = parse_lidar_bin(&bytes) else {
            return Ok(Err(SKIP_LIDAR_CORRUPT));
        };
        let lidar_to_global = self.pose_of(sd)?;
        Ok(Ok(Some(lidar_to_camera(
            &points,
            &lidar_to_global,
            camera_to_global,
        ))))
    }
}

/// A sample's lidar points in the camera frame (`None`: no sweep file), or the reason to
/// skip the sample.
type LidarPoints = Result<Option<Vec<[f64; 3]>>, &'static str>;

/// A calibrated sensor's pose on the vehicle (sensor -> ego).
fn sensor_pose(cs: &CalibratedSensorRecord, file: &Path) -> Result<Isometry3<f64>, DataError> {
    isometry(cs.translation, cs.rotation).ok_or_else(|| {
        invalid(
            file,
            "rotation",
            format!(
                "record {:?}: expected a finite translation and a non-zero quaternion [w, x, y, z], found {:?} / {:?}",
                cs.token, cs.translation, cs.rotation
            ),
        )
    })
}

/// The pinhole camera of a calibration and image size.
fn pinhole(
    cs: &CalibratedSensorRecord,
    sd: &SampleDataRecord,
    cs_file: &Path,
    sd_file: &Path,
) -> Result<Pinhole, DataError> {
    let k = &cs.camera_intrinsic;
    let square = k.len() == 3 && k.iter().all(|row| row.len() == 3);
    let finite = k.iter().flatten().all(|v| v.is_finite());
    if !(square && finite && k[0][0] > 0.0 && k[1][1] > 0.0) {
        return Err(invalid(
            cs_file,
            "camera_intrinsic",
            format!(
                "record {:?}: expected a 3 x 3 camera matrix with positive focal lengths, found {k:?}",
                cs.token()
            ),
        ));
    }
    if sd.width == 0 || sd.height == 0 {
        return Err(invalid(
            sd_file,
            "width",
            format!(
                "record {:?}: expected the image size of the camera, found {} x {}",
                sd.token, sd.width, sd.height
            ),
        ));
    }
    Ok(Pinhole {
        fx: k[0][0],
        fy: k[1][1],
        cx: k[0][2],
        cy: k[1][2],
        width: sd.width,
        height: sd.height,
    })
}

impl PrepareSource for NuScenesSource {
    fn name(&self) -> &str {
        "nuscenes"
    }

    fn meta(&self) -> DatasetMeta {
        let o = &self.options;
        let mut meta = DatasetMeta::new(
            format!("nuscenes-{}", self.db.version()),
            "nuscenes",
            &o.roi,
            &o.classes,
            o.fit,
        );
        meta.generator = Some(GeneratorMeta {
            name: "bevgraph-nuscenes".into(),
            version: NUSCENES_GT_VERSION,
            config: serde_json::json!({
                "release": self.db.version(),
                "camera": super::db::CAM_FRONT,
                "lane_resolution": super::arcline::RESOLUTION,
                "near_distance": NEAR_DISTANCE,
                "min_visible_cells": MIN_VISIBLE_CELLS,
                "split": "pon",
                "lidar_occlusion": o.lidar_occlusion,
                "category_classes": CATEGORY_CLASSES
                    .iter()
                    .map(|(c, k)| [*c, *k])
                    .collect::<Vec<_>>(),
            }),
        });
        meta
    }

    fn sample_keys(&self) -> Vec<String> {
        self.db.sample_tokens().to_vec()
    }

    fn prepare(&self, key: &str) -> Result<SampleOutcome, DataError> {
        let db = &self.db;
        let sample = db.sample.get(key).ok_or_else(|| {
            invalid(
                db.sample.file(),
                "token",
                format!("no sample with the token {key:?}"),
            )
        })?;
        let skipped = |reason: &str| {
            Ok(SampleOutcome::Skipped {
                key: key.to_owned(),
                reason: reason.to_owned(),
            })
        };
        let frames = db.key_frames(key);
        let Some(cam_token) = frames.camera.as_deref() else {
            return skipped(SKIP_NO_CAMERA);
        };
        let sd = db
            .sample_data
            .follow(cam_token, db.sample_data.file(), key, "sample_token")?;
        let cs = db.calibrated_sensor.follow(
            &sd.calibrated_sensor_token,
            db.sample_data.file(),
            &sd.token,
            "calibrated_sensor_token",
        )?;
        let camera = pinhole(cs, sd, db.calibrated_sensor.file(), db.sample_data.file())?;
        let camera_to_global = self.pose_of(sd)?;
        let scene_rec =
            db.scene
                .follow(&sample.scene_token, db.sample.file(), key, "scene_token")?;
        let log = db.log.follow(
            &scene_rec.log_token,
            db.scene.file(),
            &scene_rec.token,
            "log_token",
        )?;
        let map = self.maps.get(&log.location).ok_or_else(|| {
            invalid(
                db.log.file(),
                "location",
                format!(
                    "record {:?}: no map loaded for {:?}",
                    log.token, log.location
                ),
            )
        })?;
        let lidar = match self.lidar_points(frames.lidar.as_deref(), &camera_to_global)? {
            Ok(l) => l,
            Err(reason) => return skipped(reason),
        };
        let view = View {
            camera: &camera,
            camera_to_global: &camera_to_global,
            lidar_in_camera: lidar.as_deref(),
        };
        let annotations = db.annotations(key).map(|a| (a, db.category_name(a)));
        let o = &self.options;
        let Some(gt) = sample_ground_truth(&view, map, annotations, &o.roi, &o.classes, o.fit)
        else {
            return skipped(SKIP_DEGENERATE_CAMERA);
        };
        let ego_from_camera = sensor_pose(cs, db.calibrated_sensor.file())?;
        let (pitch, roll) = pitch_roll(&ego_from_camera.rotation);
        let mut scene = gt.scene;
        scene.token = key.to_owned();
        Ok(SampleOutcome::Ready(PreparedSample {
            token: key.to_owned(),
            split: pon_split(&scene_rec.name),
            image: self.image_path(sd),
            camera,
            camera_height: cs.translation[2],
            pitch,
            roll,
            left_hand_traffic: log.location.starts_with("singapore"),
            global: Some(GlobalPose {
                map: log.location.clone(),
                bev_to_map: gt.bev_to_map,
            }),
            scene,
            visibility: Some(gt.visibility),
        }))
    }
}

impl NuScenesSource {
    /// The image file of a camera `sample_data` record.
    pub fn image_path(&self, sd: &SampleDataRecord) -> PathBuf {
        self.db.root().join(&sd.filename)
    }
}
