//! The prediction heads on the decoder output (DETR-style MLPs).

mod lane;
mod mlp;
mod object;

pub use lane::{LaneHead, LaneHeadConfig};
pub use mlp::{Mlp, MlpConfig};
pub use object::{ObjectHead, ObjectHeadConfig};
