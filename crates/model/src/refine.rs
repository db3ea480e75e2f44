//! The refinement net (docs/model.md §1, the paper's §3.3 "Refinement net"): the object branch's
//! instance estimates turned into a semantic BEV map of `C + 1` classes (the last one the
//! background), trained separately with no gradient into the main network.
//!
//! ```text
//! ObjectOutput ─ render_objects (host) ─ boxes   [B, C+1, R, K]     (R x K = 196 x 200)
//! FeatureMaps.head      ─ warp_to_bev(/4) ─ features [B, Ch, R/4, K/4]  (49 x 50)
//! FeatureMaps.low_level ─ warp_to_bev(/2) ─ skip     [B, Cs, R/2, K/2]  (98 x 100)
//!                                RefineNet ─ logits  [B, C+1, R, K]
//! ```
//!
//! # The three pieces
//!
//! - **Box renderer** ([`render_boxes`], [`render_objects`]): every estimated box (the five
//!   [`BoxParams`]) is rasterised on the label grid of docs/protocol.md §1 with the evaluation's
//!   own rule ([`box_cells`]: metric corners, [`Roi::metres_to_pixel`],
//!   [`geom::rasterise_convex`], sides at least [`MIN_BOX_SIDE`] as in post-processing), and
//!   every covered cell gets the box's `C + 1` class probabilities (softmax of the class
//!   logits). The maps of all boxes are summed and clipped to `[0, 1]`. **The no-object
//!   channel is rendered too**, as the reference code does (its map has `probs.shape[1] =
//!   C + 1` channels) and as the paper states (`sum_i M[h, w, i] = 1` inside a box): a box
//!   the network is unsure of then says so in the last channel instead of looking like a
//!   weak box of nothing. Only boxes whose object score (the largest real-class
//!   probability, as [`crate::PostProcess`] scores them) is `>= min_score` are rendered (the
//!   reference code renders its matched estimates in training and those with score `>=
//!   0.5` at inference; we render the same selection in both). It runs on host data: no
//!   gradient flows through it.
//! - **BEV warp** ([`warp_grid`], [`warp_to_bev`]): for the centre of each cell of a BEV
//!   grid `f` times coarser than the label grid, the flat-world ground point `(x, h, z)`
//!   (`h` the camera height) is projected into the image ([`Pinhole::project`]) and the
//!   feature map is sampled there with `grid_sample_2d` (bilinear, zero padding). Cells that
//!   project outside the image or lie behind the camera read zeros.
//! - **Network** ([`RefineNet`]): the reference code's decoder (`Decoder` / `Refine` /
//!   `ResBlock` in its `detr.py`), with its widths scaled by [`RefineConfig::hidden`] (256
//!   there): the warped stride-16 features, the box map average-pooled to the same grid and
//!   two coordinate channels go through a 3x3 convolution and two residual blocks at R/4;
//!   the warped stride-4 skip map (plus coordinates) through a 3x3 convolution and a residual
//!   block at R/2; the coarse branch is upsampled and added, two more residual blocks, a 3x3
//!   convolution to `C + 1` logits at R/2, bilinear upsampling to R. Our one addition
//!   ([`RefineConfig::box_shortcut`], on by default): a 1x1 convolution of the
//!   full-resolution box map added to the logits, so that the exact box outlines reach the
//!   output without passing through the quarter-resolution grid.
//!
//! # Conventions
//!
//! - BEV cells: cell `(row, col)` of the label grid is the point
//!   [`Roi::pixel_to_metres`]`([col, row])`, the convention the box rasteriser (OpenCV's
//!   `fillConvexPoly`, pixel centres at integer coordinates) uses. A cell `(i, j)` of the
//!   grid `f` times coarser covers label cells `f i .. f i + f - 1` (rows) and likewise in
//!   columns, so its centre is the label-grid pixel `[f j + (f - 1) / 2, f i + (f - 1) / 2]`;
//!   average pooling by `f` and bilinear upsampling with `align_corners = false` keep that
//!   layout.
//! - Image pixels: integer coordinates are pixel centres (as [`Pinhole`] and the synthetic
//!   renderer). A feature map of stride `s` has cell `a` centred on image pixel
//!   `s a + (s - 1) / 2`.
//! - `grid_sample_2d` in burn 0.22.1 (checked in its source, burn 0.22's API):
//!   `grid[..., 0]` is x (width), `grid[..., 1]` y (height), `(-1, -1)` the top-left;
//!   [`GridSampleOptions::default`] is bilinear, zero padding and **`align_corners =
//!   false`** (PyTorch's default): -1 and +1 are the outer edges of the border pixels, so
//!   pixel `i` of `n` is at `(2 i + 1) / n - 1`. An image pixel coordinate `u` of an image
//!   `W` wide is therefore `g = (2 u + 1) / W - 1` for every feature map whose size is
//!   `W / s` (exact when `s` divides the image size, as for 448 x 800 and the presets).
//!   Invalid cells get the grid value [`OUTSIDE`], far enough outside that all four
//!   bilinear taps are padding.

use std::path::Path;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, softmax};
use burn::tensor::module::{avg_pool2d, interpolate};
use burn::tensor::ops::{AvgPoolOptions, GridSampleOptions, InterpolateMode, InterpolateOptions};
use geom::{BevBox, Pinhole, Point, Roi, Spans};

use crate::boxes::BoxParams;
use crate::checkpoint::{CheckpointError, checkpoint_files, read_weights, write_checkpoint};
use crate::config::{ConfigError, StsuConfig};
use crate::input::StsuInput;
use crate::output::ObjectOutput;
use crate::postprocess::MIN_BOX_SIDE;
use crate::stsu::FeatureMaps;

/// How much coarser than the label grid the stride-16 features are warped (the reference
/// code's 49 x 50 for 196 x 200).
pub const COARSE: usize = 4;
/// How much coarser than the label grid the skip map is warped (98 x 100).
pub const FINE: usize = 2;
/// The normalised grid value of a cell that sees nothing (outside the image, behind the
/// camera): every bilinear tap falls in the zero padding.
pub const OUTSIDE: f32 = -4.0;

/// The refinement net's config file name in a refine checkpoint directory.
pub const CONFIG_FILE: &str = "refine.json";
/// The refinement net's weights file name in a refine checkpoint directory.
pub const WEIGHTS_FILE: &str = "refine.bpk";

/// Settings added to [`RefineConfig`] after refine checkpoints were first written, as
/// `(path of the object, field, JSON value)` ([`crate::CONFIG_ADDITIONS`]'s form): the value
/// gives the behaviour from before the setting existed. [`load`] fills them in.
pub const REFINE_CONFIG_ADDITIONS: [(&str, &str, &str); 2] = [
    ("", "inputs", "\"Bevgraph\""),
    ("", "fixed_camera_height", "null"),
];

/// How the refinement net's inputs are made from the main network's outputs.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RefineInputs {
    /// Ours (see the [module docs](self)): boxes rendered on the label grid with the
    /// evaluation's rule and average-pooled for the coarse branch, cell centres warped with
    /// the camera's height, pixel centres at integer coordinates.
    Bevgraph,
    /// The STSU reference code's `refine_obj_seg` and `get_selected_objects`, for the
    /// weights of an imported `coord_refiner` (docs/model.md §4.3): the boxes' corners as its
    /// `PostProcess` computes them, rendered straight onto the coarse grid
    /// (`cv2.fillConvexPoly` of the rounded corners times 50 x 49); its BEV grids (`Resampler`:
    /// ground points `x_min + j s` across and `z_max + 2 - i s` in depth, cell corners, not
    /// centres, 2 m beyond the far edge at row 0); its image normalisation `2 u / W - 1`
    /// clamped to `[-1.1, 1.1]`; its channel order (features, coordinates, boxes); and a
    /// sample with no box to render gets no refinement (its map is all background).
    StsuReference,
}

/// Configuration of a [`RefineNet`]. [`RefineConfig::for_model`] fills in the channels of
/// a main network; [`RefineConfig::tiny`] is for tests.
#[derive(Config, Debug)]
pub struct RefineConfig {
    /// Object classes `C` (the net predicts `C + 1`, the last the background).
    pub num_classes: usize,
    /// Channels of the stride-16 map ([`FeatureMaps::head`]: the ASPP's channels).
    pub feature_channels: usize,
    /// Channels of the stride-4 skip map ([`FeatureMaps::low_level`]).
    pub skip_channels: usize,
    /// Width of every layer (the reference code's `mdim`: 256).
    #[config(default = 256)]
    pub hidden: usize,
    /// Append two coordinate channels (x and y in `[-1, 1]` across the grid) to both warped
    /// inputs, as the reference code does.
    #[config(default = true)]
    pub coords: bool,
    /// Add a 1x1 convolution of the full-resolution box map to the logits (ours; the
    /// reference code has no such path).
    #[config(default = true)]
    pub box_shortcut: bool,
    /// Boxes whose object score is `>=` this are rendered.
    #[config(default = 0.3)]
    pub min_score: f64,
    /// The BEV region `[x_min, x_max, z_min, z_max]` (metres), as the main network's
    /// post-processing.
    #[config(default = "[-25.0, 25.0, 1.0, 50.0]")]
    pub roi: [f64; 4],
    /// The label grid's cell size (metres).
    #[config(default = 0.25)]
    pub resolution: f64,
    /// How the inputs are rendered and warped.
    #[config(default = "RefineInputs::Bevgraph")]
    pub inputs: RefineInputs,
    /// Warp with this camera height (metres) whatever the camera's: the reference code's
    /// grids assume 1.7 m, and its weights expect them.
    #[config(default = "None")]
    pub fixed_camera_height: Option<f64>,
}

impl RefineConfig {
    /// The refinement net for `model`: its classes, head and low-level channels and ROI,
    /// the reference code's width (256).
    pub fn for_model(model: &StsuConfig) -> Self {
        let pp = &model.postprocess;
        RefineConfig::new(
            model.classes.len(),
            model.head.aspp.channels,
            model.backbone.low_level_channels(),
        )
        .with_roi(pp.roi)
        .with_resolution(pp.resolution)
    }

    /// Whether this net can refine the outputs of `model`: the same classes, feature and
    /// skip channels, region and resolution as [`RefineConfig::for_model`] gives.
    ///
    /// # Errors
    /// A message naming the first setting that differs and both values.
    pub fn check_fits(&self, model: &StsuConfig) -> Result<(), String> {
        let want = Self::for_model(model);
        let pairs = [
            ("num_classes", self.num_classes, want.num_classes),
            (
                "feature_channels",
                self.feature_channels,
                want.feature_channels,
            ),
            ("skip_channels", self.skip_channels, want.skip_channels),
        ];
        for (name, have, need) in pairs {
            if have != need {
                return Err(format!(
                    "{name} is {have}, the network's is {need} (trained for another network)"
                ));
            }
        }
        if self.roi != want.roi || self.resolution != want.resolution {
            return Err(format!(
                "region {:?} at {} m, the network's is {:?} at {} m",
                self.roi, self.resolution, want.roi, want.resolution
            ));
        }
        Ok(())
    }

    /// The reference code's `coord_refiner` for `model` (the [`StsuConfig::stsu_reference`]
    /// network): its inputs ([`RefineInputs::StsuReference`]), no box shortcut, the
    /// camera height fixed at 1.7 m, boxes scoring at least 0.3 (its validator's
    /// `object_thresh`).
    pub fn stsu_reference(model: &StsuConfig) -> Self {
        Self::for_model(model)
            .with_box_shortcut(false)
            .with_min_score(0.3)
            .with_inputs(RefineInputs::StsuReference)
            .with_fixed_camera_height(Some(1.7))
    }

    /// A net small enough for unit tests: for [`StsuConfig::tiny`], width 8.
    pub fn tiny() -> Self {
        Self::for_model(&StsuConfig::tiny()).with_hidden(8)
    }

    /// The region as a [`Roi`].
    pub fn roi(&self) -> Roi {
        let [x_min, x_max, z_min, z_max] = self.roi;
        Roi {
            x_min,
            x_max,
            z_min,
            z_max,
            resolution: self.resolution,
        }
    }

    /// The label grid `[rows, cols]` (196 x 200 by default).
    pub fn grid(&self) -> [usize; 2] {
        let roi = self.roi();
        [roi.rows(), roi.cols()]
    }

    /// Checks the sizes, the threshold and the region (whose grid must be a multiple of
    /// [`COARSE`] cells in both directions).
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the bad setting.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.num_classes == 0
            || self.feature_channels == 0
            || self.skip_channels == 0
            || self.hidden == 0
        {
            return bad(format!(
                "refine: num_classes, feature_channels, skip_channels and hidden must be positive, got {}, {}, {}, {}",
                self.num_classes, self.feature_channels, self.skip_channels, self.hidden
            ));
        }
        if !(0.0..=1.0).contains(&self.min_score) {
            return bad(format!(
                "refine.min_score must be in [0, 1], got {}",
                self.min_score
            ));
        }
        let roi = self.roi();
        roi.validate()
            .map_err(|e| ConfigError::Invalid(format!("refine.roi: {e}")))?;
        let [rows, cols] = self.grid();
        if !rows.is_multiple_of(COARSE) || !cols.is_multiple_of(COARSE) {
            return bad(format!(
                "refine.roi: the grid of {rows} x {cols} cells must be a multiple of {COARSE} in both directions"
            ));
        }
        if let Some(h) = self.fixed_camera_height
            && !(h.is_finite() && h > 0.0)
        {
            return bad(format!(
                "refine.fixed_camera_height must be a positive number of metres, got {h}"
            ));
        }
        if self.inputs == RefineInputs::StsuReference && (!self.coords || self.box_shortcut) {
            return bad(
                "refine.inputs StsuReference is the reference code's decoder: it needs coords = true and box_shortcut = false"
                    .into(),
            );
        }
        Ok(())
    }

    /// Builds the net on `device`.
    ///
    /// # Panics
    /// On an invalid configuration: call [`RefineConfig::validate`] first for the reason.
    pub fn init(&self, device: &Device) -> RefineNet {
        if let Err(e) = self.validate() {
            panic!("invalid refine configuration: {e}");
        }
        let h = self.hidden;
        let extra = if self.coords { 2 } else { 0 };
        let c1 = self.num_classes + 1;
        let res = || ResBlock::new(h, device);
        RefineNet {
            conv_fm: conv3x3(self.feature_channels + c1 + extra, h, device),
            res_mm1: res(),
            res_mm2: res(),
            conv_inter: conv3x3(self.skip_channels + extra, h, device),
            res_side: res(),
            conv_fs: conv3x3(h, h, device),
            res_fs: res(),
            res_mm: res(),
            res_tot: res(),
            pred: conv3x3(h, c1, device),
            box_shortcut: self
                .box_shortcut
                .then(|| Conv2dConfig::new([c1, c1], [1, 1]).init(device)),
            coords: self.coords,
            stsu_reference: self.inputs == RefineInputs::StsuReference,
        }
    }
}

fn conv3x3(cin: usize, cout: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(device)
}

/// The reference code's residual block (pre-activation, no normalisation):
/// `x + conv2(relu(conv1(relu(x))))`, 3x3 convolutions, channels kept.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// The first 3x3 convolution.
    pub conv1: Conv2d,
    /// The second 3x3 convolution.
    pub conv2: Conv2d,
}

impl ResBlock {
    fn new(channels: usize, device: &Device) -> Self {
        ResBlock {
            conv1: conv3x3(channels, channels, device),
            conv2: conv3x3(channels, channels, device),
        }
    }

    /// # Shapes
    /// - `x`: `[B, C, H, W]` -> `[B, C, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let r = self
            .conv2
            .forward(relu(self.conv1.forward(relu(x.clone()))));
        x + r
    }
}

/// The refinement net's inputs, on one device.
#[derive(Clone, Debug)]
pub struct RefineInput {
    /// The rendered boxes in `[0, 1]`: `[B, C + 1, R, K]` ([`render_objects`]), or
    /// `[B, C + 1, R / 4, K / 4]` for [`RefineInputs::StsuReference`]
    /// ([`render_objects_reference`]).
    pub boxes: Tensor<4>,
    /// The stride-16 features warped to the BEV, `[B, feature_channels, R / 4, K / 4]`.
    pub features: Tensor<4>,
    /// The stride-4 skip map warped to the BEV, `[B, skip_channels, R / 2, K / 2]`.
    pub skip: Tensor<4>,
}

impl RefineInput {
    /// The inputs for one batch of the main network: its object estimates rendered (host
    /// side), its feature maps warped with the batch's cameras. Everything is computed on
    /// the device of `maps` (use the plain device for the frozen network).
    pub fn new(
        cfg: &RefineConfig,
        objects: &ObjectOutput,
        maps: &FeatureMaps,
        input: &StsuInput,
    ) -> Self {
        let device = maps.head.device();
        let roi = cfg.roi();
        let [_, _, h, w] = input.images.dims();
        let mut cameras = warp_cameras(input);
        if let Some(height) = cfg.fixed_camera_height {
            for c in &mut cameras {
                c.height = height;
            }
        }
        match cfg.inputs {
            RefineInputs::Bevgraph => RefineInput {
                boxes: render_objects(objects, &roi, cfg.min_score, &device),
                features: warp_to_bev(maps.head.clone(), &cameras, [h, w], &roi, COARSE),
                skip: warp_to_bev(maps.low_level.clone(), &cameras, [h, w], &roi, FINE),
            },
            RefineInputs::StsuReference => {
                let warp = |map: &Tensor<4>, factor| {
                    let grid = cameras
                        .iter()
                        .flat_map(|c| reference_warp_grid(&roi, factor, c, [h, w]))
                        .collect();
                    sample_bev(map.clone(), grid, &roi, factor)
                };
                RefineInput {
                    boxes: render_objects_reference(
                        objects,
                        [roi.rows() / COARSE, roi.cols() / COARSE],
                        cfg.min_score,
                        &device,
                    ),
                    features: warp(&maps.head, COARSE),
                    skip: warp(&maps.low_level, FINE),
                }
            }
        }
    }

    /// The same inputs on `device` (e.g. the autodiff device of the training loop).
    pub fn to_device(self, device: &Device) -> Self {
        RefineInput {
            boxes: self.boxes.to_device(device),
            features: self.features.to_device(device),
            skip: self.skip.to_device(device),
        }
    }
}

/// The refinement net (see the [module docs](self)). Field names follow the reference
/// code's `Decoder` (`convFM`, `ResMM1`, ..., `pred2`).
#[derive(Module, Debug)]
pub struct RefineNet {
    /// 3x3 from warped features + pooled boxes (+ coordinates) to `hidden`, at R / 4.
    pub conv_fm: Conv2d,
    /// Residual block at R / 4.
    pub res_mm1: ResBlock,
    /// Residual block at R / 4.
    pub res_mm2: ResBlock,
    /// 3x3 from the warped skip map (+ coordinates) to `hidden`, at R / 2.
    pub conv_inter: Conv2d,
    /// Residual block of the skip branch.
    pub res_side: ResBlock,
    /// 3x3 of the skip branch in the merge block (`Refine.convFS`).
    pub conv_fs: Conv2d,
    /// Residual block of the skip branch in the merge block (`Refine.ResFS`).
    pub res_fs: ResBlock,
    /// Residual block after the merge (`Refine.ResMM`).
    pub res_mm: ResBlock,
    /// Residual block after the merge block (`Res_tot`).
    pub res_tot: ResBlock,
    /// 3x3 to the `C + 1` logits at R / 2 (`pred2`).
    pub pred: Conv2d,
    /// 1x1 of the full-resolution box map added to the logits (ours).
    pub box_shortcut: Option<Conv2d>,
    /// Whether coordinate channels are appended.
    pub coords: bool,
    /// The reference code's inputs ([`RefineInputs::StsuReference`]): boxes on the coarse
    /// grid, its channel order, no refinement of a sample without boxes.
    pub stsu_reference: bool,
}

impl RefineNet {
    /// # Shapes
    /// - `input.boxes`: `[B, C + 1, R, K]` (`[B, C + 1, R / 4, K / 4]` for the reference's
    ///   inputs); `input.features`: `[B, Ch, R / 4, K / 4]`; `input.skip`: `[B, Cs, R / 2, K / 2]`
    /// - returns the logits `[B, C + 1, R, K]` (the last class the background)
    pub fn forward(&self, input: RefineInput) -> Tensor<4> {
        let RefineInput {
            boxes,
            features,
            skip,
        } = input;
        let [b, _, half_rows, half_cols] = skip.dims();
        let (rows, cols) = (half_rows * FINE, half_cols * FINE);
        let device = skip.device();
        let coarse_coords = || coordinates(b, [rows / COARSE, cols / COARSE], &device);
        let coarse = if self.stsu_reference {
            // The reference's `cat([warped features, mesh, rendered boxes])`.
            vec![features, coarse_coords(), boxes.clone()]
        } else {
            let pooled = avg_pool2d(boxes.clone(), AvgPoolOptions::new([COARSE, COARSE]));
            let mut coarse = vec![features, pooled];
            if self.coords {
                coarse.push(coarse_coords());
            }
            coarse
        };
        let mut side = vec![skip];
        if self.coords {
            side.push(coordinates(b, [half_rows, half_cols], &device));
        }
        let m4 = self.res_mm2.forward(
            self.res_mm1
                .forward(self.conv_fm.forward(Tensor::cat(coarse, 1))),
        );
        let r2 = self
            .res_side
            .forward(self.conv_inter.forward(Tensor::cat(side, 1)));
        let s = self.res_fs.forward(self.conv_fs.forward(r2));
        let m = self
            .res_mm
            .forward(s + resize(m4, [rows / FINE, cols / FINE]));
        let m2 = self.res_tot.forward(m);
        let logits = resize(self.pred.forward(relu(m2)), [rows, cols]);
        match &self.box_shortcut {
            Some(conv) => logits + conv.forward(boxes),
            None => logits,
        }
    }

    /// The class probabilities of [`RefineNet::forward`] (softmax over the classes). With
    /// the reference's inputs a sample without any rendered box is not refined (its
    /// validator only calls `refine_obj_seg` when an object passes): its map is the
    /// background with probability 1.
    ///
    /// # Shapes
    /// - as [`RefineNet::forward`]; returns `[B, C + 1, R, K]`, summing to 1 per cell
    pub fn probabilities(&self, input: RefineInput) -> Tensor<4> {
        let boxes = self.stsu_reference.then(|| input.boxes.clone());
        let probs = softmax(self.forward(input), 1);
        let Some(boxes) = boxes else {
            return probs;
        };
        let [b, c1, rows, cols] = probs.dims();
        let empty = boxes
            .sum_dim(1)
            .sum_dim(2)
            .sum_dim(3)
            .equal_elem(0.0)
            .expand([b, c1, rows, cols]);
        let mut background = vec![0.0f32; c1 * rows * cols];
        background[(c1 - 1) * rows * cols..].fill(1.0);
        let background = Tensor::<4>::from_data(
            TensorData::new(background, [1, c1, rows, cols]),
            &probs.device(),
        )
        .expand([b, c1, rows, cols]);
        probs.mask_where(empty, background)
    }
}

/// Bilinear resize with `align_corners = false` (the reference code's `F.interpolate`).
fn resize(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(false)
            .with_output_size(size),
    )
}

/// Two channels, x then y, each `linspace(-1, 1)` across the grid's columns / rows.
///
/// # Shapes
/// - returns `[B, 2, H, W]`
fn coordinates(b: usize, [h, w]: [usize; 2], device: &Device) -> Tensor<4> {
    let lin = |n: usize, k: usize| {
        if n > 1 {
            -1.0 + 2.0 * k as f32 / (n - 1) as f32
        } else {
            0.0
        }
    };
    let mut v = Vec::with_capacity(2 * h * w);
    v.extend((0..h).flat_map(|_| (0..w).map(move |c| lin(w, c))));
    v.extend((0..h).flat_map(|r| (0..w).map(move |_| lin(h, r))));
    Tensor::<4>::from_data(TensorData::new(v, [1, 2, h, w]), device).expand([b, 2, h, w])
}

/// One box to render: its parameters and its `C + 1` class probabilities.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoredBox {
    /// The five parameters, as the network predicts them.
    pub params: BoxParams,
    /// The class probabilities, no-object last.
    pub probs: Vec<f32>,
}

/// The label-grid cells of a box: the metric box of [`BoxParams::to_metres`] with sides at
/// least [`MIN_BOX_SIDE`] (as [`crate::PostProcess`] emits it), its corners through
/// [`Roi::metres_to_pixel`] and [`geom::rasterise_convex`] on the `rows x cols` grid of
/// `roi`: the cells the evaluation gives the emitted object.
pub fn box_cells(params: &BoxParams, roi: &Roi) -> Spans {
    let b = params.to_metres(roi);
    geom::box_cells(
        &BevBox::new(
            b.center,
            b.length.max(MIN_BOX_SIDE),
            b.width.max(MIN_BOX_SIDE),
            b.yaw,
        ),
        roi,
    )
}

/// Renders `boxes` into a `channels x rows x cols` map (row-major, channel first): each
/// box adds its probabilities to its [`box_cells`], then every value is clipped to
/// `[0, 1]`. Probabilities beyond `channels` are ignored, missing ones count as 0.
pub fn render_boxes(boxes: &[ScoredBox], channels: usize, roi: &Roi) -> Vec<f32> {
    let (rows, cols) = (roi.rows(), roi.cols());
    let plane = rows * cols;
    let mut map = vec![0.0f32; channels * plane];
    for b in boxes {
        let cells = box_cells(&b.params, roi);
        for (c, &p) in b.probs.iter().enumerate().take(channels) {
            if p == 0.0 {
                continue;
            }
            let base = c * plane;
            for (row, c0, c1) in cells.iter() {
                let start = base + row as usize * cols;
                for v in &mut map[start + c0 as usize..=start + c1 as usize] {
                    *v += p;
                }
            }
        }
    }
    for v in &mut map {
        *v = v.clamp(0.0, 1.0);
    }
    map
}

/// The boxes of sample `s` whose object score (largest real-class probability) is `>=
/// min_score`, from host copies of the softmax probabilities `[B, M, C + 1]` and the boxes
/// `[B, M, 5]`.
fn selected_boxes(
    probs: &[f32],
    boxes: &[f32],
    s: usize,
    m: usize,
    c1: usize,
    min_score: f64,
) -> Vec<ScoredBox> {
    (0..m)
        .filter_map(|q| {
            let p = &probs[(s * m + q) * c1..(s * m + q + 1) * c1];
            let score = p[..c1 - 1].iter().copied().fold(0.0f32, f32::max);
            if f64::from(score) < min_score {
                return None;
            }
            let b = &boxes[(s * m + q) * 5..(s * m + q + 1) * 5];
            Some(ScoredBox {
                params: BoxParams::from_array([0, 1, 2, 3, 4].map(|i| f64::from(b[i]))),
                probs: p.to_vec(),
            })
        })
        .collect()
}

/// Renders the object branch's estimates of every sample ([`render_boxes`] of the boxes
/// scoring `>= min_score`, probabilities from the softmax of the class logits) onto
/// `device`. Host data: no gradient flows through it.
///
/// # Shapes
/// - `objects.logits`: `[B, M, C + 1]`, `objects.boxes`: `[B, M, 5]`
/// - returns `[B, C + 1, R, K]`
pub fn render_objects(
    objects: &ObjectOutput,
    roi: &Roi,
    min_score: f64,
    device: &Device,
) -> Tensor<4> {
    render_selected(
        objects,
        min_score,
        [roi.rows(), roi.cols()],
        device,
        |boxes, channels| render_boxes(boxes, channels, roi),
    )
}

/// The boxes of every sample scoring `>= min_score` (probabilities: the softmax of the
/// class logits), each sample's drawn by `render(boxes, C + 1)` into `C + 1` planes of
/// `grid`, onto `device`.
fn render_selected(
    objects: &ObjectOutput,
    min_score: f64,
    grid: [usize; 2],
    device: &Device,
    render: impl Fn(&[ScoredBox], usize) -> Vec<f32>,
) -> Tensor<4> {
    let [b, m, c1] = objects.logits.dims();
    let probs = host(softmax(objects.logits.clone(), 2));
    let boxes = host(objects.boxes.clone());
    let mut map = Vec::with_capacity(b * c1 * grid[0] * grid[1]);
    for s in 0..b {
        map.extend(render(
            &selected_boxes(&probs, &boxes, s, m, c1, min_score),
            c1,
        ));
    }
    Tensor::from_data(TensorData::new(map, [b, c1, grid[0], grid[1]]), device)
}

/// The corners of a box `[u, w, long, short, angle]` of the reference code's object head
/// as its `PostProcess` computes them, in float32 and in its order of operations: the long
/// side `(cos a L, |sin a| L)`, the short side `(-sgn(cos a) sin a S, |cos a| S)` in the
/// normalised `(u, w)` frame, the corner `c + long / 2 + short / 2` and the three others by
/// subtraction, then `(x, 1 - y)`: `[column, row]` fractions of the label grid (row 0 the
/// far edge).
pub fn reference_corners([u, w, long, short, angle]: [f32; 5]) -> [[f32; 2]; 4] {
    let (sin, cos) = (angle.sin(), angle.cos());
    let long_v = [cos * long, (sin * long).abs()];
    // torch.sign: 0 at 0 (f32::signum would give 1).
    let sign = if cos > 0.0 {
        1.0
    } else if cos < 0.0 {
        -1.0
    } else {
        0.0
    };
    let short_v = [-sign * sin * short, (cos * short).abs()];
    let up = [
        u + long_v[0] / 2.0 + short_v[0] / 2.0,
        w + long_v[1] / 2.0 + short_v[1] / 2.0,
    ];
    let sub = |a: [f32; 2], b: [f32; 2]| [a[0] - b[0], a[1] - b[1]];
    let short_up = sub(up, short_v);
    let long_up = sub(up, long_v);
    let rest = sub(long_up, short_v);
    [up, short_up, rest, long_up].map(|[x, y]| [2.0 * x - x, 1.0 - y])
}

/// Renders `boxes` as the reference code's `get_selected_objects` does for its refinement
/// net: on a `rows x cols` grid (its 49 x 50), each box's [`reference_corners`] times
/// `(cols, rows)` rounded and filled (`cv2.fillConvexPoly`, [`geom::rasterise_convex`]),
/// its `C + 1` probabilities added to the covered cells (in float64), every value clipped
/// to `[0, 1]`. Returns `channels x rows x cols` values, row-major, channel first.
pub fn render_boxes_reference(
    boxes: &[ScoredBox],
    channels: usize,
    [rows, cols]: [usize; 2],
) -> Vec<f32> {
    let plane = rows * cols;
    let mut map = vec![0.0f64; channels * plane];
    for b in boxes {
        // The parameters came from float32 outputs: the conversion back is exact.
        let params = b.params.to_array().map(|v| v as f32);
        let px: Vec<Point> = reference_corners(params)
            .iter()
            .map(|&[x, y]| [f64::from(x) * cols as f64, f64::from(y) * rows as f64])
            .collect();
        let cells = geom::rasterise_convex(&px, rows, cols);
        for (c, &p) in b.probs.iter().enumerate().take(channels) {
            let base = c * plane;
            for (row, c0, c1) in cells.iter() {
                let start = base + row as usize * cols;
                for v in &mut map[start + c0 as usize..=start + c1 as usize] {
                    *v += f64::from(p);
                }
            }
        }
    }
    map.into_iter().map(|v| v.clamp(0.0, 1.0) as f32).collect()
}

/// [`render_objects`] with the reference code's rendering ([`render_boxes_reference`]) on
/// the `grid = [rows, cols]` of its refinement net's coarse branch.
///
/// # Shapes
/// - `objects.logits`: `[B, M, C + 1]`, `objects.boxes`: `[B, M, 5]`
/// - returns `[B, C + 1, rows, cols]`
pub fn render_objects_reference(
    objects: &ObjectOutput,
    grid: [usize; 2],
    min_score: f64,
    device: &Device,
) -> Tensor<4> {
    render_selected(objects, min_score, grid, device, |boxes, channels| {
        render_boxes_reference(boxes, channels, grid)
    })
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("converted to f32: {e:?}"))
}

/// The camera of one sample for the warp: intrinsics at the image tensor's resolution (the
/// `width` / `height` fields are not used) and the camera height (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpCamera {
    /// The pinhole at the image tensor's resolution.
    pub camera: Pinhole,
    /// Height of the camera above the ground.
    pub height: f64,
}

/// The batch's cameras as the network saw them (the intrinsics of `input`, already scaled
/// to its image size).
pub fn warp_cameras(input: &StsuInput) -> Vec<WarpCamera> {
    let [_, _, h, w] = input.images.dims();
    let k = host(input.intrinsics.clone());
    let heights = host(input.camera_height.clone());
    heights
        .iter()
        .enumerate()
        .map(|(s, &height)| WarpCamera {
            camera: Pinhole {
                fx: f64::from(k[4 * s]),
                fy: f64::from(k[4 * s + 1]),
                cx: f64::from(k[4 * s + 2]),
                cy: f64::from(k[4 * s + 3]),
                width: u32::try_from(w).unwrap_or(u32::MAX),
                height: u32::try_from(h).unwrap_or(u32::MAX),
            },
            height: f64::from(height),
        })
        .collect()
}

/// The metric point at the centre of cell `(i, j)` of the grid `factor` times coarser than
/// the label grid of `roi` (see the [module docs](self)).
pub fn bev_cell_centre(roi: &Roi, factor: usize, i: usize, j: usize) -> Point {
    let half = (factor as f64 - 1.0) / 2.0;
    roi.pixel_to_metres([(factor * j) as f64 + half, (factor * i) as f64 + half])
}

/// The `grid_sample_2d` grid of one camera: for every cell of the grid `factor` times
/// coarser than the label grid, the normalised image position `(x, y)` of its flat-world
/// ground point, or [`OUTSIDE`] for both where it is behind the camera or outside the
/// `image_size = [H, W]` image.
///
/// # Shapes
/// - returns `rows / factor * cols / factor * 2` values, row-major `[R', K', 2]`
pub fn warp_grid(roi: &Roi, factor: usize, cam: &WarpCamera, image_size: [usize; 2]) -> Vec<f32> {
    let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
    let [h, w] = image_size.map(|n| n as f64);
    let mut grid = Vec::with_capacity(rows * cols * 2);
    for i in 0..rows {
        for j in 0..cols {
            let [x, z] = bev_cell_centre(roi, factor, i, j);
            let seen = cam
                .camera
                .project([x, cam.height, z])
                .filter(|&[u, v]| u >= -0.5 && u < w - 0.5 && v >= -0.5 && v < h - 0.5);
            match seen {
                Some([u, v]) => {
                    grid.push(((2.0 * u + 1.0) / w - 1.0) as f32);
                    grid.push(((2.0 * v + 1.0) / h - 1.0) as f32);
                }
                None => grid.extend([OUTSIDE, OUTSIDE]),
            }
        }
    }
    grid
}

/// Warps an image feature map to the BEV grid `factor` times coarser than the label grid
/// of `roi`, one camera per sample, with [`warp_grid`] and `grid_sample_2d` (bilinear,
/// zeros outside, `align_corners = false`). Differentiable in `features` on an autodiff
/// device; the grid is a constant.
///
/// # Shapes
/// - `features`: `[B, C, Hf, Wf]`, a map of an image of `image_size = [H, W]`
/// - returns `[B, C, rows / factor, cols / factor]`
///
/// # Panics
/// If `cameras.len()` is not the batch size.
pub fn warp_to_bev(
    features: Tensor<4>,
    cameras: &[WarpCamera],
    image_size: [usize; 2],
    roi: &Roi,
    factor: usize,
) -> Tensor<4> {
    let [b, _, _, _] = features.dims();
    assert_eq!(cameras.len(), b, "one camera per sample");
    let grid: Vec<f32> = cameras
        .iter()
        .flat_map(|c| warp_grid(roi, factor, c, image_size))
        .collect();
    sample_bev(features, grid, roi, factor)
}

/// Samples `features` at `grid` (one [`warp_grid`]-shaped block per sample) with
/// `grid_sample_2d` (bilinear, zero padding, `align_corners = false`).
fn sample_bev(features: Tensor<4>, grid: Vec<f32>, roi: &Roi, factor: usize) -> Tensor<4> {
    let [b, _, _, _] = features.dims();
    let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
    let grid = Tensor::<4>::from_data(
        TensorData::new(grid, [b, rows, cols, 2]),
        &features.device(),
    );
    features.grid_sample_2d(grid, GridSampleOptions::default())
}

/// The reference code's `Resampler` grid for the grid `factor` times coarser than the
/// label grid of `roi` (cell size `s = factor x resolution`): cell `(i, j)` is the ground
/// point `(x_min + j s, h, z_max + 2 - i s)` (its `_make_grid`: `arange` from the near edge
/// plus 2 m, reversed), projected with the camera (intrinsics of the network's input
/// image) and normalised as `2 u / W - 1`, `2 v / H - 1` (its `u / W_f * 2 - 1` on a
/// stride-`f` map whose calibration is divided by `f`, which is the same where `f`
/// divides the image size), clamped to `[-1.1, 1.1]`. Points at or behind the camera
/// plane (never, for a region in front of it) get [`OUTSIDE`].
///
/// # Shapes
/// - returns `rows / factor * cols / factor * 2` values, row-major `[R', K', 2]`
pub fn reference_warp_grid(
    roi: &Roi,
    factor: usize,
    cam: &WarpCamera,
    image_size: [usize; 2],
) -> Vec<f32> {
    let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
    let step = factor as f64 * roi.resolution;
    let [h, w] = image_size.map(|n| n as f64);
    let k = &cam.camera;
    let mut grid = Vec::with_capacity(rows * cols * 2);
    for i in 0..rows {
        let z = roi.z_max + 2.0 - i as f64 * step;
        for j in 0..cols {
            let x = roi.x_min + j as f64 * step;
            if z <= 0.0 {
                grid.extend([OUTSIDE, OUTSIDE]);
                continue;
            }
            let u = (k.fx * x + k.cx * z) / z;
            let v = (k.fy * cam.height + k.cy * z) / z;
            grid.push((2.0 * u / w - 1.0).clamp(-1.1, 1.1) as f32);
            grid.push((2.0 * v / h - 1.0).clamp(-1.1, 1.1) as f32);
        }
    }
    grid
}

/// Saves the net and its config into `dir` (created if needed): `dir/refine.bpk` then
/// `dir/refine.json`, each atomically (`scene::write_bytes_atomic`).
///
/// # Errors
/// [`CheckpointError::Io`] naming the file that could not be written,
/// [`CheckpointError::Config`] for a config that does not validate.
pub fn save(dir: &Path, net: &RefineNet, config: &RefineConfig) -> Result<(), CheckpointError> {
    let config_path = dir.join(CONFIG_FILE);
    config.validate().map_err(|e| CheckpointError::Config {
        path: config_path.clone(),
        message: e.to_string(),
    })?;
    let json = burn::config::config_to_json(config);
    write_checkpoint(
        dir,
        &config_path,
        WEIGHTS_FILE,
        net,
        &json,
        |path, bytes| scene::write_bytes_atomic(path, bytes).map_err(|e| e.to_string()),
    )
}

/// Whether `dir` holds a refine checkpoint (both files).
pub fn exists(dir: &Path) -> bool {
    dir.join(CONFIG_FILE).is_file() && dir.join(WEIGHTS_FILE).is_file()
}

/// Loads the refine checkpoint in `dir` onto `device`.
///
/// # Errors
/// [`CheckpointError::MissingDir`] / [`CheckpointError::MissingFile`] naming what is
/// absent, [`CheckpointError::Config`] for an unreadable or invalid config,
/// [`CheckpointError::Mismatch`] listing the keys and shapes that do not fit.
pub fn load(dir: &Path, device: &Device) -> Result<(RefineNet, RefineConfig), CheckpointError> {
    let (config_path, weights_path, text) = checkpoint_files(dir, CONFIG_FILE, WEIGHTS_FILE)?;
    let config_err = |message: String| CheckpointError::Config {
        path: config_path.clone(),
        message,
    };
    let text = crate::config::with_additions(&text, &REFINE_CONFIG_ADDITIONS);
    let (config, unknown) = scene::json::from_slice_reporting_unknown::<RefineConfig>(&text, "");
    if !unknown.is_empty() {
        return Err(config_err(format!(
            "settings this bevgraph does not know: {} (a refinement net of a newer bevgraph, or an edited config?)",
            unknown.join(", ")
        )));
    }
    let config = config.map_err(|e| config_err(e.to_string()))?;
    config.validate().map_err(|e| config_err(e.to_string()))?;
    let mut net = config.init(device);
    read_weights(&mut net, weights_path)?;
    Ok((net, config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_centres_follow_the_rasteriser_convention() {
        let roi = Roi::default();
        // Label cell (0, 0) is the far-left corner point of the ROI.
        assert_eq!(bev_cell_centre(&roi, 1, 0, 0), [-25.0, 50.0]);
        // Coarse cell (0, 0) at factor 4 is the centre of label cells 0..=3: 1.5 cells in.
        let c = bev_cell_centre(&roi, 4, 0, 0);
        assert!((c[0] + 25.0 - 1.5 * 0.25).abs() < 1e-12, "{c:?}");
        assert!((c[1] - 50.0 + 1.5 * 0.25).abs() < 1e-12, "{c:?}");
    }

    #[test]
    fn validation_names_the_setting() {
        assert_eq!(RefineConfig::tiny().validate(), Ok(()));
        let bad = RefineConfig::tiny().with_hidden(0);
        assert!(matches!(bad.validate(), Err(ConfigError::Invalid(m)) if m.contains("hidden")));
        let bad = RefineConfig::tiny().with_roi([-25.0, 25.25, 1.0, 50.0]);
        assert!(
            matches!(bad.validate(), Err(ConfigError::Invalid(m)) if m.contains("multiple of 4"))
        );
        assert_eq!(RefineConfig::tiny().check_fits(&StsuConfig::tiny()), Ok(()));
        let other = RefineConfig {
            num_classes: 3,
            ..RefineConfig::tiny()
        };
        assert_eq!(
            other.check_fits(&StsuConfig::tiny()),
            Err("num_classes is 3, the network's is 6 (trained for another network)".into())
        );
        let bad = RefineConfig::tiny().with_min_score(1.5);
        assert!(matches!(bad.validate(), Err(ConfigError::Invalid(m)) if m.contains("min_score")));
    }
}
