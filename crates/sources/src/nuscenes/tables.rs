//! The records of the nuScenes tables (`DATAROOT/v1.0-*/<table>.json`), one struct per table,
//! with nuScenes' own field names and types so that they read and write the official files
//! with `serde_json` unchanged.
//!
//! Conventions of the format (nuScenes schema, v1.0): every record has a unique `token`;
//! links to other records are tokens, and an absent link (`prev` of the first sample, for
//! instance) is the empty string. Translations are metres `[x, y, z]`, rotations unit
//! quaternions `[w, x, y, z]`, timestamps microseconds since the Unix epoch. Unknown fields
//! are ignored when reading (later releases add some).

use serde::{Deserialize, Serialize};

/// The file name of a table: `<name>.json`.
pub(crate) fn table_file(name: &str) -> String {
    format!("{name}.json")
}

/// A record with a token: the key of a table's index.
pub trait Record {
    /// The table's name (`scene`, `sample_data`, ...): its file is `<name>.json`.
    const TABLE: &'static str;
    /// The record's unique token.
    fn token(&self) -> &str;
}

macro_rules! record {
    ($ty:ty, $table:literal) => {
        impl Record for $ty {
            const TABLE: &'static str = $table;
            fn token(&self) -> &str {
                &self.token
            }
        }
    };
}

/// `scene.json`: a 20 s sequence of one log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// Unique token.
    pub token: String,
    /// The log the scene comes from.
    pub log_token: String,
    /// Number of samples (key frames) in the scene.
    pub nbr_samples: u32,
    /// The first sample.
    pub first_sample_token: String,
    /// The last sample.
    pub last_sample_token: String,
    /// Name, e.g. `scene-0061`: the PON split lists name scenes this way.
    pub name: String,
    /// Free text.
    pub description: String,
}
record!(SceneRecord, "scene");

/// `sample.json`: a key frame (about 2 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleRecord {
    /// Unique token.
    pub token: String,
    /// Microseconds since the Unix epoch.
    pub timestamp: i64,
    /// Previous sample of the scene, `""` for the first.
    pub prev: String,
    /// Next sample of the scene, `""` for the last.
    pub next: String,
    /// The scene.
    pub scene_token: String,
}
record!(SampleRecord, "sample");

/// `sample_data.json`: one sensor reading (an image, a point cloud).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleDataRecord {
    /// Unique token.
    pub token: String,
    /// The sample it belongs to (the nearest key frame for sweeps).
    pub sample_token: String,
    /// The ego pose at the reading's timestamp.
    pub ego_pose_token: String,
    /// The sensor's calibration.
    pub calibrated_sensor_token: String,
    /// Microseconds since the Unix epoch.
    pub timestamp: i64,
    /// `jpg`, `pcd`, ...
    pub fileformat: String,
    /// True for the readings of the key frames (the annotated ones).
    pub is_key_frame: bool,
    /// Image height in pixels (0 for point clouds).
    pub height: u32,
    /// Image width in pixels (0 for point clouds).
    pub width: u32,
    /// Path relative to the data root, e.g. `samples/CAM_FRONT/....jpg`.
    pub filename: String,
    /// Previous reading of the same sensor, `""` for the first.
    pub prev: String,
    /// Next reading of the same sensor, `""` for the last.
    pub next: String,
}
record!(SampleDataRecord, "sample_data");

/// `calibrated_sensor.json`: a sensor's pose on the vehicle (sensor -> ego) and intrinsics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedSensorRecord {
    /// Unique token.
    pub token: String,
    /// The sensor.
    pub sensor_token: String,
    /// Sensor origin in the ego frame, metres.
    pub translation: [f64; 3],
    /// Sensor -> ego rotation, quaternion `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// 3 × 3 camera matrix (rows) for cameras; empty for other sensors.
    pub camera_intrinsic: Vec<Vec<f64>>,
}
record!(CalibratedSensorRecord, "calibrated_sensor");

/// `sensor.json`: a sensor type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorRecord {
    /// Unique token.
    pub token: String,
    /// `CAM_FRONT`, `LIDAR_TOP`, ...
    pub channel: String,
    /// `camera`, `lidar` or `radar`.
    pub modality: String,
}
record!(SensorRecord, "sensor");

/// `ego_pose.json`: the vehicle's pose (ego -> global) at a timestamp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EgoPoseRecord {
    /// Unique token.
    pub token: String,
    /// Microseconds since the Unix epoch.
    pub timestamp: i64,
    /// Ego -> global rotation, quaternion `[w, x, y, z]`.
    pub rotation: [f64; 4],
    /// Ego origin in the global (map) frame, metres.
    pub translation: [f64; 3],
}
record!(EgoPoseRecord, "ego_pose");

/// `sample_annotation.json`: one 3D box of an object instance at a sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleAnnotationRecord {
    /// Unique token.
    pub token: String,
    /// The sample.
    pub sample_token: String,
    /// The object instance.
    pub instance_token: String,
    /// Visibility bin (`visibility.json`), `"1"` .. `"4"`; may be `""`.
    pub visibility_token: String,
    /// Attributes (`attribute.json`).
    pub attribute_tokens: Vec<String>,
    /// Box centre in the global frame, metres.
    pub translation: [f64; 3],
    /// Box size `[width, length, height]`, metres.
    pub size: [f64; 3],
    /// Box -> global rotation, quaternion `[w, x, y, z]` (the box's length runs along its x).
    pub rotation: [f64; 4],
    /// Previous annotation of the instance, `""` for the first.
    pub prev: String,
    /// Next annotation of the instance, `""` for the last.
    pub next: String,
    /// Lidar points inside the box.
    pub num_lidar_pts: i64,
    /// Radar points inside the box.
    pub num_radar_pts: i64,
}
record!(SampleAnnotationRecord, "sample_annotation");

/// `instance.json`: one object, annotated over several samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceRecord {
    /// Unique token.
    pub token: String,
    /// Its category.
    pub category_token: String,
    /// Number of annotations.
    pub nbr_annotations: u32,
    /// The first annotation.
    pub first_annotation_token: String,
    /// The last annotation.
    pub last_annotation_token: String,
}
record!(InstanceRecord, "instance");

/// `category.json`: an object category, e.g. `vehicle.car`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CategoryRecord {
    /// Unique token.
    pub token: String,
    /// Dotted name, e.g. `vehicle.car`, `human.pedestrian.adult`.
    pub name: String,
    /// Free text.
    pub description: String,
    /// The lidarseg class index (present in the newer releases only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<u32>,
}
record!(CategoryRecord, "category");

/// `attribute.json`: a property of an instance that can change (e.g. `vehicle.moving`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttributeRecord {
    /// Unique token.
    pub token: String,
    /// Dotted name.
    pub name: String,
    /// Free text.
    pub description: String,
}
record!(AttributeRecord, "attribute");

/// `visibility.json`: a visibility bin (fraction of the box visible in the 6 cameras).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisibilityRecord {
    /// Unique token, `"1"` .. `"4"`.
    pub token: String,
    /// `v0-40`, `v40-60`, `v60-80`, `v80-100`.
    pub level: String,
    /// Free text.
    pub description: String,
}
record!(VisibilityRecord, "visibility");

/// `log.json`: one drive; its `location` names the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogRecord {
    /// Unique token.
    pub token: String,
    /// The log file name.
    pub logfile: String,
    /// The vehicle's name.
    pub vehicle: String,
    /// `YYYY-MM-DD`.
    pub date_captured: String,
    /// `singapore-onenorth`, `singapore-hollandvillage`, `singapore-queenstown` or
    /// `boston-seaport`: the map expansion file is `maps/expansion/<location>.json`.
    pub location: String,
}
record!(LogRecord, "log");

/// `map.json`: a rasterised semantic map (the expansion maps are separate files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapRecord {
    /// Unique token.
    pub token: String,
    /// The logs recorded on this map.
    pub log_tokens: Vec<String>,
    /// `semantic_prior`.
    pub category: String,
    /// Path of the mask PNG, relative to the data root.
    pub filename: String,
}
record!(MapRecord, "map");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_read_and_write_the_official_field_names() {
        // A record as it appears in v1.0-mini's sample_data.json.
        let text = r#"{"token": "t", "sample_token": "s", "ego_pose_token": "e",
            "calibrated_sensor_token": "c", "timestamp": 1532402927612460, "fileformat": "jpg",
            "is_key_frame": true, "height": 900, "width": 1600,
            "filename": "samples/CAM_FRONT/x.jpg", "prev": "", "next": "n"}"#;
        let r: SampleDataRecord = serde_json::from_str(text).expect("parse");
        assert_eq!(r.timestamp, 1_532_402_927_612_460);
        assert_eq!(r.token(), "t");
        let back: SampleDataRecord =
            serde_json::from_str(&serde_json::to_string(&r).expect("write")).expect("reparse");
        assert_eq!(back, r);
        assert_eq!(table_file(SampleDataRecord::TABLE), "sample_data.json");
    }

    #[test]
    fn category_index_is_optional() {
        let old: CategoryRecord =
            serde_json::from_str(r#"{"token": "a", "name": "vehicle.car", "description": ""}"#)
                .expect("parse");
        assert_eq!(old.index, None);
        assert!(
            !serde_json::to_string(&old)
                .expect("write")
                .contains("index")
        );
        let new: CategoryRecord = serde_json::from_str(
            r#"{"token": "a", "name": "vehicle.car", "description": "", "index": 17}"#,
        )
        .expect("parse");
        assert_eq!(new.index, Some(17));
    }
}
