//! Pictures of bevgraph scenes, drawn like the paper's figures.
//!
//! - [`draw_bev`]: a scene seen from above over the region of interest, far at the top: a
//!   dark background with the visibility mask as a lighter area, a faint 10 m grid, the ego
//!   camera and its field of view, objects as class-coloured rotated boxes with a heading
//!   mark, and every centerline as an anti-aliased curve with a **green start** and a
//!   **red end** dot (traffic flows from green to red). Predicted lanes fade with their
//!   score; [`Selection::predictions`] applies the score thresholds and merges junctions
//!   ([`scene::merge_junctions`]) first. [`BevFrame`] is its metres-to-pixels mapping.
//! - [`project_lanes_onto_image`] / [`project_scene_onto_image`]: the scene drawn onto the
//!   camera image, each BEV point lifted onto the ground plane ([`Ground`]) and projected
//!   with [`geom::Pinhole::project`].
//! - [`side_by_side`], [`row`], [`grid`]: panels in a row and thumbnails in a grid;
//!   [`caption`] / [`caption_rgba`] and [`draw_text`]: short labels in a small bitmap font.
//!
//! Drawing uses `tiny-skia`; pictures are `image` buffers, to be encoded by the caller.
//! Everything is deterministic: the same scene gives the same pixels.
//!
//! # Example
//!
//! ```
//! use geom::Roi;
//! use scene::{Centerline, Scene};
//! use viz::{BevFrame, BevStyle, draw_bev};
//!
//! let mut scene = Scene::new("demo");
//! scene.lanes.lanes.push(Centerline {
//!     points: vec![[-1.8, 2.0], [-1.7, 20.0], [-1.5, 41.0]],
//!     score: None,
//! });
//! let roi = Roi::default();
//! let style = BevStyle::default();
//! let img = draw_bev(&scene, &roi, &style);
//! assert_eq!(img.dimensions(), (400, 400));
//!
//! // The lane starts green and ends red.
//! let frame = BevFrame::new(&roi, &style);
//! let [c, r] = frame.to_pixel([-1.8, 2.0]);
//! assert_eq!(img.get_pixel(c as u32, r as u32).0, [40, 220, 60, 255]);
//! let [c, r] = frame.to_pixel([-1.5, 41.0]);
//! assert_eq!(img.get_pixel(c as u32, r as u32).0, [235, 40, 40, 255]);
//! ```

mod bev;
mod canvas;
mod compose;
mod font;
mod overlay;
pub mod palette;
mod select;

#[cfg(test)]
mod tests;

pub use bev::{
    BevFrame, BevStyle, LaneColours, SEMANTIC_ALPHA, SEMANTIC_FLOOR, draw_bev, semantic_alpha,
};
pub use compose::{GAP, grid, row, side_by_side};
pub use font::{caption, caption_rgba, draw_text, draw_text_rgb, text_size};
pub use overlay::{Ground, OverlayStyle, project_lanes_onto_image, project_scene_onto_image};
pub use select::Selection;
