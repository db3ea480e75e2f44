//! The network's input: images plus, per sample, the camera and the traffic side.

use burn::prelude::*;
use geom::Pinhole;

/// One sample's camera and traffic side, as host values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleCamera {
    /// The camera; its `width` / `height` say at which resolution the intrinsics are given
    /// (they are rescaled to the image tensor's size by [`StsuInput::new`]).
    pub camera: Pinhole,
    /// Camera height above the ground (metres, > 0).
    pub height: f64,
    /// Left-hand traffic (e.g. Singapore): selects the second query set.
    pub left_hand_traffic: bool,
}

/// A batch for [`crate::Stsu::forward`].
#[derive(Clone, Debug)]
pub struct StsuInput {
    /// RGB images in `[0, 1]`, `[B, 3, H, W]` (the network normalises them).
    pub images: Tensor<4>,
    /// `[B, 4]`: `fx, fy, cx, cy` in pixels of `images`.
    pub intrinsics: Tensor<2>,
    /// `[B]`: camera height above the ground in metres.
    pub camera_height: Tensor<1>,
    /// `[B]`: true for left-hand traffic (the second query set), false for right-hand.
    pub left_hand_traffic: Tensor<1, Bool>,
}

impl StsuInput {
    /// A batch from images and one [`SampleCamera`] per image: each camera is scaled from
    /// its own `width x height` to the images' `W x H` ([`Pinhole::scaled`]); a camera with
    /// a zero size is taken as already at the images' resolution.
    ///
    /// # Panics
    /// If `cameras.len()` is not the batch size of `images`.
    pub fn new(images: Tensor<4>, cameras: &[SampleCamera]) -> Self {
        let [b, _, h, w] = images.dims();
        assert_eq!(cameras.len(), b, "one camera per image");
        let device = images.device();
        let mut intr = Vec::with_capacity(4 * b);
        for c in cameras {
            let k = c.camera.resized_to(w as u32, h as u32);
            intr.extend([k.fx, k.fy, k.cx, k.cy].map(|v| v as f32));
        }
        let heights: Vec<f32> = cameras.iter().map(|c| c.height as f32).collect();
        let left: Vec<bool> = cameras.iter().map(|c| c.left_hand_traffic).collect();
        StsuInput {
            images,
            intrinsics: Tensor::from_data(TensorData::new(intr, [b, 4]), &device),
            camera_height: Tensor::from_data(TensorData::new(heights, [b]), &device),
            left_hand_traffic: Tensor::from_data(TensorData::new(left, [b]), &device),
        }
    }

    /// The batch size.
    pub fn batch_size(&self) -> usize {
        self.images.dims()[0]
    }

    /// The same batch on `device`.
    #[must_use]
    pub fn to_device(&self, device: &Device) -> Self {
        StsuInput {
            images: self.images.clone().to_device(device),
            intrinsics: self.intrinsics.clone().to_device(device),
            camera_height: self.camera_height.clone().to_device(device),
            left_hand_traffic: self.left_hand_traffic.clone().to_device(device),
        }
    }

    /// Samples `start..start + len` of the batch.
    pub fn narrow(&self, start: usize, len: usize) -> Self {
        StsuInput {
            images: self.images.clone().narrow(0, start, len),
            intrinsics: self.intrinsics.clone().narrow(0, start, len),
            camera_height: self.camera_height.clone().narrow(0, start, len),
            left_hand_traffic: self.left_hand_traffic.clone().narrow(0, start, len),
        }
    }
}
