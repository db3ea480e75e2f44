//! nuScenes: typed readers for the tables (`v1.0-*/<table>.json`) and the map expansion
//! (`maps/expansion/<location>.json`), and the ground truth of SPEC §4 per CAM_FRONT key
//! frame.
//!
//! - [`tables`]: one record struct per table, nuScenes' field names (read and written with
//!   `serde_json`).
//! - [`map`]: the map expansion layers (lanes, lane connectors, arcline paths,
//!   connectivity, and the geometry layers).

pub mod arcline;
pub mod map;
pub mod tables;
