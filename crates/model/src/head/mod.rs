//! The DeepLab v3+ style head between the backbone and the transformer.

mod aspp;
mod deeplab;

pub use aspp::{Aspp, AsppConfig};
pub use deeplab::{DeepLabHead, DeepLabHeadConfig};
