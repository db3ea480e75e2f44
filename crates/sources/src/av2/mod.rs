//! Argoverse 2 sensor logs -> ground truth (docs/protocol.md §4, applied as for nuScenes).
//!
//! [`Av2Source::open`] finds the logs under a dataroot (the dataroot itself, its
//! sub-directories, or theirs: `DATAROOT/{train,val,test}/<log_id>/` as the dataset is
//! distributed); every `sensors/cameras/ring_front_center/<timestamp_ns>.jpg` is one sample,
//! with the token `<log_id>_<timestamp_ns>` (the reference code's Argoverse naming).
//! [`Av2Log`] reads one log's files ([`feather`] tables, the [`map`]) and makes the ground
//! truth of one frame:
//!
//! | step | here |
//! | --- | --- |
//! | pose of a frame | the ego pose at exactly the image's timestamp (`city_SE3_egovehicle`; AV2 records one per camera frame), else the frame is skipped |
//! | to the camera frame | city → ego → `ring_front_center` (quaternions w, x, y, z, nalgebra f64); keep the camera's `(x, z)`: x right, z forward (docs/protocol.md §1) |
//! | lanes | `VEHICLE` and `BUS` lane segments (`BIKE` with [`Av2Options::bike_lanes`]); centerline = mean of the boundaries resampled to 10 points by normalised arc length (av2-api's convention, [`map`]), in travel order; a lane is considered when one of its points is within 100 m (L1, city xy) of the camera |
//! | visible cells, 10-cell rule, fit | the synthetic world's helpers: the centerline cut into steps of at most 0.25 m, cells of the ROI grid inside the horizontal FOV, lanes with fewer than 10 visible cells dropped, 3 control points in travel order |
//! | incidence | the map's `successors`, restricted to kept lanes |
//! | objects | the boxes of the annotated lidar sweep nearest in time (within [`Av2Options::max_sweep_gap_ns`]), moved from the ego frame at the sweep to the camera at the frame through the city frame; the 4 bottom corners; kept when a corner's cell is in ROI ∩ FOV; class by [`CATEGORY_CLASSES`] |
//! | visibility | the horizontal-FOV mask, less the cells beyond the deepest lidar return on their ray when the log has its sweeps (`sensors/lidar/<timestamp_ns>.feather`, the one nearest in time; PON's occlusion, as the reference code) |
//! | camera | `ring_front_center` intrinsics (portrait 1550 × 2048; distortion not applied), scaled when the image on disk is a resized copy; height, pitch and roll relative to the ego frame's ground plane |
//! | split | the log's parent directory: `train`, `val`; `test` and anything else are unassigned |
//! | traffic | right-hand (all six AV2 cities are in the US) |
//!
//! The reference code's own Argoverse (1) path labels in the ego frame (x forward) instead
//! of the camera frame; here the camera frame is used, as for nuScenes, so that the two
//! datasets share one convention.

pub mod feather;
pub mod log;
pub mod map;
pub mod source;

pub use log::{
    Annotations, Av2GroundTruth, Av2Log, CameraCalibration, Cuboid, EgoPoses, LidarVisibility, Pose,
};
pub use map::{Av2Map, LaneSegment, LaneType};
pub use source::Av2Source;

use geom::{Parametrisation, Roi};
use scene::ClassList;

/// The camera whose frames are the samples.
pub const FRONT_CAMERA: &str = "ring_front_center";

/// Version of the ground-truth rules of this module (recorded in `dataset.json`).
pub const AV2_GT_VERSION: u32 = 1;

/// Argoverse 2 annotation categories and the class each maps to (following the reference
/// code's Argoverse mapping: riders go with their vehicle's class). Categories not listed
/// (`BOLLARD`, `CONSTRUCTION_CONE`, `SIGN`, `STROLLER`, `ANIMAL`, `WHEELED_RIDER`...)
/// are not objects of the scene; a class missing from the dataset's class list (e.g.
/// `trailer` with the paper's six classes) is left out too.
pub const CATEGORY_CLASSES: &[(&str, &str)] = &[
    ("REGULAR_VEHICLE", "car"),
    ("LARGE_VEHICLE", "truck"),
    ("BOX_TRUCK", "truck"),
    ("TRUCK", "truck"),
    ("TRUCK_CAB", "truck"),
    ("BUS", "bus"),
    ("ARTICULATED_BUS", "bus"),
    ("SCHOOL_BUS", "bus"),
    ("PEDESTRIAN", "pedestrian"),
    ("OFFICIAL_SIGNALER", "pedestrian"),
    ("BICYCLE", "bicycle"),
    ("BICYCLIST", "bicycle"),
    ("MOTORCYCLE", "motorcycle"),
    ("MOTORCYCLIST", "motorcycle"),
    ("VEHICULAR_TRAILER", "trailer"),
];

/// The class of an Argoverse 2 category ([`CATEGORY_CLASSES`]).
pub fn category_class(category: &str) -> Option<&'static str> {
    CATEGORY_CLASSES
        .iter()
        .find(|(c, _)| *c == category)
        .map(|&(_, class)| class)
}

/// How the Argoverse 2 ground truth is made.
#[derive(Clone, Debug, PartialEq)]
pub struct Av2Options {
    /// The BEV region of interest and grid.
    pub roi: Roi,
    /// The object classes of the dataset.
    pub classes: ClassList,
    /// The parametrisation of the Bezier fits.
    pub fit: Parametrisation,
    /// Whether bike lanes are lanes of the graph (default: no, as the nuScenes lanes the
    /// paper uses are for vehicles).
    pub bike_lanes: bool,
    /// The largest time (ns) between a frame and the annotated sweep whose boxes it gets;
    /// a frame farther from every sweep of an annotated log is skipped. Default 100 ms
    /// (the lidar runs at 10 Hz: a frame is at most 50 ms from a sweep).
    pub max_sweep_gap_ns: i64,
}

impl Default for Av2Options {
    fn default() -> Self {
        Av2Options {
            roi: Roi::default(),
            classes: ClassList::paper(),
            fit: Parametrisation::ChordLength,
            bike_lanes: false,
            max_sweep_gap_ns: 100_000_000,
        }
    }
}

impl Av2Options {
    /// Whether lanes of type `t` are part of the lane graph.
    pub fn uses(&self, t: LaneType) -> bool {
        match t {
            LaneType::Vehicle | LaneType::Bus => true,
            LaneType::Bike => self.bike_lanes,
        }
    }
}
