//! nuScenes: typed readers for the tables (`v1.0-*/<table>.json`) and the map expansion
//! (`maps/expansion/<location>.json`), and the ground truth of docs/protocol.md §4 per `CAM_FRONT`
//! key frame, served to the `prepare` driver by [`NuScenesSource`].
//!
//! - [`tables`]: one record struct per table, nuScenes' field names (read and written with
//!   `serde_json`).
//! - [`map`]: the map expansion layers (lanes, lane connectors, arcline paths,
//!   connectivity, and the geometry layers).
//! - [`arcline`]: arcline paths to poses, exactly as nuscenes-devkit.
//! - [`db`]: [`NuScenes`], the tables read (streaming), indexed by token and checked.
//! - [`lanes`]: [`LaneMap`], a map's centerlines discretised once, with successors.
//! - [`gt`]: the ground truth of one view (pose chain, lanes, objects, occlusion).
//! - [`split`]: the PON train / val scene lists.
//! - [`source`]: [`NuScenesSource`], the driver's source.
//!
//! ```no_run
//! use sources::nuscenes::{NuScenesOptions, NuScenesSource};
//! use sources::prepare::{PrepareSource, SampleOutcome};
//!
//! let src = NuScenesSource::open("/data/nuscenes".as_ref(), Some("v1.0-mini"),
//!                                NuScenesOptions::default())?;
//! for key in src.sample_keys().iter().take(3) {
//!     if let SampleOutcome::Ready(s) = src.prepare(key)? {
//!         println!("{}: {} lanes", s.token, s.scene.lanes.lanes.len());
//!     }
//! }
//! # Ok::<(), dataset::DataError>(())
//! ```

pub mod arcline;
pub mod db;
pub mod from_synthetic;
pub mod gt;
pub mod lanes;
pub mod map;
pub mod source;
pub mod split;
pub mod tables;

pub use db::NuScenes;
pub use lanes::LaneMap;
pub use source::{NuScenesOptions, NuScenesSource};
