//! The STSU network as an ONNX graph: the model's modules walked through their public
//! fields, emitting the same operations as their `forward`s.

use std::f64::consts::PI;

use burn::nn::attention::MultiHeadAttention;
use burn::nn::conv::Conv2d;
use burn::nn::pool::MaxPool2d;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, PaddingConfig2d};
use burn::prelude::*;
use model::backbone::{
    Activation, Backbone, BasicBlock, Bottleneck, ConvBnAct, InvertedResidual, MobileNetLayer,
    MobileNetV2, ResBlock, ResNet,
};
use model::head::{Aspp, DeepLabHead};
use model::heads::{LaneHead, Mlp, ObjectHead};
use model::position::{ABOVE_HORIZON, PositionEncoding};
use model::transformer::{TransformerDecoderLayer, TransformerEncoderLayer};
use model::{Stsu, StsuConfig};
use prost::Message;

use crate::ExportError;
use crate::fold::{ConvWeights, conv_weights, host};
use crate::graph::{CONTRIB_DOMAIN, Graph, GraphStats, Val, value_info};
use crate::proto::{ModelProto, OperatorSetIdProto, StringStringEntryProto, data_type};

/// The opset the graph is written for.
pub const OPSET: i64 = 17;
/// The ONNX IR version written (IR 8 goes with opset 17).
pub const IR_VERSION: i64 = 8;

/// Input names, in order.
pub const INPUTS: [&str; 4] = ["images", "intrinsics", "camera_height", "left_hand_traffic"];
/// Output names, in order.
pub const OUTPUTS: [&str; 6] = [
    "lane_logits",
    "lane_control",
    "assoc_features",
    "assoc_logits",
    "object_logits",
    "object_boxes",
];
/// The extra output of a network with the reference code's endpoint head (after
/// [`OUTPUTS`]): `lane_endpoints [B, N, 2, 2]`.
pub const ENDPOINTS_OUTPUT: &str = "lane_endpoints";
/// Metadata key holding the model's resolved [`StsuConfig`] (burn Config JSON).
pub const META_CONFIG: &str = "bevgraph.config";
/// Metadata key holding the input size the graph was exported for, `"HxW"`.
pub const META_INPUT_SIZE: &str = "bevgraph.input_size";
/// Metadata key holding [`GraphStats::flops`].
pub const META_FLOPS: &str = "bevgraph.flops_per_image";

/// How the graph writes multi-head attention.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AttentionOps {
    /// Standard ONNX operators (MatMul, Softmax, Transpose, Reshape): any runtime.
    #[default]
    Portable,
    /// ONNX Runtime's fused `com.microsoft.MultiHeadAttention` contrib operator (CPU and
    /// CUDA execution providers): faster on ONNX Runtime, refused by other runtimes.
    OrtFused,
}

/// What to export.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// The input image size `[H, W]` the graph is built for (the batch axis stays
    /// dynamic). Default: the config's `input_size`.
    pub input_size: Option<[usize; 2]>,
    /// How attention is written (default: portable).
    pub attention: AttentionOps,
}

/// An exported network.
#[derive(Clone, Debug)]
pub struct Exported {
    /// The ONNX model.
    pub model: ModelProto,
    /// Its counts (nodes, weights, FLOPs per image).
    pub stats: GraphStats,
    /// The input size `[H, W]` it was built for.
    pub input_size: [usize; 2],
}

impl Exported {
    /// The serialised `.onnx` file.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.model.encode_to_vec()
    }
}

/// Exports `net`, built from `config`, as an ONNX model.
///
/// The graph takes `images [B, 3, H, W]` (RGB in `[0, 1]`), `intrinsics [B, 4]`
/// (`fx, fy, cx, cy` in pixels of the `H x W` images), `camera_height [B]` (metres) and
/// `left_hand_traffic [B]` (bool); the positional encodings are computed inside the graph
/// from the camera inputs, as [`PositionEncoding::forward`]. It returns the last decoder
/// layer's heads, the tensors of [`model::StsuOutput`] (auxiliary layers are left out):
/// `lane_logits [B, N, K]` (K = 2, or 3 for the reference layout), `lane_control
/// [B, N, R, 2]`, `assoc_features [B, N, delta]`, `assoc_logits [B, N, N]`,
/// `object_logits [B, M, C + 1]`, `object_boxes [B, M, 5]`, and [`ENDPOINTS_OUTPUT`] when
/// the lane head has the reference code's endpoint head.
/// Batch norms are folded into the convolutions; dropout is the identity (inference).
/// The config is stored in the model's metadata ([`META_CONFIG`]).
///
/// # Errors
/// [`ExportError::Unsupported`] for a setting the writer does not handle (named), and
/// [`ExportError::Weights`] when a weight cannot be read.
pub fn export(
    net: &Stsu,
    config: &StsuConfig,
    options: &ExportOptions,
) -> Result<Exported, ExportError> {
    let [h, w] = options.input_size.unwrap_or(config.input_size);
    if h == 0 || w == 0 {
        return Err(ExportError::Unsupported(format!(
            "input size {h}x{w}: both sides must be positive"
        )));
    }
    // The model folds its batch norms into the convolutions (`Stsu::fold_batch_norm`,
    // idempotent); the graph then holds convolutions only.
    let net = &net.clone().fold_batch_norm();
    let mut e = Emitter {
        g: Graph::default(),
        batch: None,
        attention: options.attention,
    };
    let images = Val {
        name: INPUTS[0].to_owned(),
        shape: vec![1, 3, h, w],
    };
    let intrinsics = Val {
        name: INPUTS[1].to_owned(),
        shape: vec![1, 4],
    };
    let height = Val {
        name: INPUTS[2].to_owned(),
        shape: vec![1],
    };
    let left = Val {
        name: INPUTS[3].to_owned(),
        shape: vec![1],
    };
    e.batch = Some(batch_dim(&mut e.g, &intrinsics));

    let x = e.normalize(&images, net.pixel_mean, net.pixel_std);
    let features = e.backbone(&x, &net.backbone)?;
    let head = e.deeplab(&features, &net.head)?;
    let src = e.conv(&head, &net.input_proj, "input_proj")?;
    let [d, hf, wf] = [src.shape[1], src.shape[2], src.shape[3]];
    let pos = e.position(&net.position, [hf, wf], [h, w], &intrinsics, &height)?;
    let src = e.tokens(&src);
    let pos = e.tokens(&pos);
    let query_pos = e.queries(net, &left)?;
    let mut memory = src;
    for (i, layer) in net.transformer.encoder.layers.iter().enumerate() {
        memory = e.encoder_layer(
            &memory,
            &pos,
            layer,
            &format!("transformer.encoder.layers.{i}"),
        )?;
    }
    let mut tgt = if net.transformer.query_as_target {
        query_pos.clone()
    } else {
        // DETR's zero target, as `q - q` of the (finite) query embeddings: tract's
        // optimiser fails on a constant-filled tensor fed to a MatMul with a symbolic batch.
        e.g.binary("Sub", &query_pos, &query_pos)
    };
    for (i, layer) in net.transformer.decoder.layers.iter().enumerate() {
        tgt = e.decoder_layer(
            &tgt,
            &query_pos,
            &memory,
            &pos,
            layer,
            &format!("transformer.decoder.layers.{i}"),
        )?;
    }
    let hs = e.layer_norm(
        &tgt,
        &net.transformer.decoder.norm,
        "transformer.decoder.norm",
    )?;
    let n = net.query_embed.weight.dims()[0];
    let m = net.object_embed.weight.dims()[0];
    let lanes_hs = e.g.slice(&hs, 1, 0, n);
    let objects_hs = e.g.slice(&hs, 1, n, n + m);
    let lanes = e.lane_head(&lanes_hs, &net.lane_head)?;
    let objects = e.object_head(&objects_hs, &net.object_head)?;
    debug_assert_eq!(d, query_pos.shape[2]);

    let float = data_type::FLOAT;
    let inputs = vec![
        value_info(
            INPUTS[0],
            float,
            &[None, Some(3), Some(h), Some(w)],
            "RGB images in [0, 1], NCHW",
        ),
        value_info(
            INPUTS[1],
            float,
            &[None, Some(4)],
            "fx, fy, cx, cy in pixels of the images",
        ),
        value_info(
            INPUTS[2],
            float,
            &[None],
            "camera height above the ground, metres",
        ),
        value_info(
            INPUTS[3],
            data_type::BOOL,
            &[None],
            "left-hand traffic (the second query set)",
        ),
    ];
    let docs = [
        "centerline detection logits (softmax entry 1: lane)",
        "Bezier control points (u, v), normalised BEV, start first",
        "association features",
        "association logits: [b, i, j] = lane j follows lane i",
        "object class logits, the last class is no object",
        "boxes: u, v, long side, short side, yaw",
    ];
    let values = [lanes.0, lanes.1, lanes.2, lanes.3, objects.0, objects.1];
    let output = |(v, name, doc): (Val, &str, &str)| {
        let mut dims: Vec<Option<usize>> = v.shape.iter().map(|&s| Some(s)).collect();
        dims[0] = None;
        let info = value_info(name, float, &dims, doc);
        (v, info)
    };
    let mut outputs: Vec<_> = values
        .into_iter()
        .zip(OUTPUTS)
        .zip(docs)
        .map(|((v, name), doc)| output((v, name, doc)))
        .collect();
    if let Some(endpoints) = lanes.4 {
        outputs.push(output((
            endpoints,
            ENDPOINTS_OUTPUT,
            "centerline end points (start, end), (u, v) normalised BEV: the reference code's endpoint head",
        )));
    }
    let (graph, stats) = e.g.finish("stsu", inputs, outputs);
    let meta = |k: &str, v: String| StringStringEntryProto {
        key: Some(k.to_owned()),
        value: Some(v),
    };
    let mut opset_import = vec![OperatorSetIdProto {
        domain: Some(String::new()),
        version: Some(OPSET),
    }];
    if stats.uses_contrib {
        opset_import.push(OperatorSetIdProto {
            domain: Some(CONTRIB_DOMAIN.to_owned()),
            version: Some(1),
        });
    }
    let model = ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import,
        producer_name: Some("bevgraph".to_owned()),
        producer_version: Some(env!("CARGO_PKG_VERSION").to_owned()),
        doc_string: Some(
            "STSU (Can et al., ICCV 2021): one front-camera image to BEV centerlines and objects"
                .to_owned(),
        ),
        graph: Some(graph),
        metadata_props: vec![
            meta(META_CONFIG, burn::config::config_to_json(config)),
            meta(META_INPUT_SIZE, format!("{h}x{w}")),
            meta(META_FLOPS, stats.flops.to_string()),
        ],
    };
    Ok(Exported {
        model,
        stats,
        input_size: [h, w],
    })
}

/// The runtime batch size as a 1-element int64 tensor (`Shape(x)[0:1]`).
fn batch_dim(g: &mut Graph, x: &Val) -> Val {
    let s = g.shape_of(x);
    g.slice(&s, 0, 0, 1)
}

struct Emitter {
    g: Graph,
    batch: Option<Val>,
    attention: AttentionOps,
}

fn pads(p: &PaddingConfig2d, path: &str) -> Result<[usize; 4], ExportError> {
    match p {
        PaddingConfig2d::Valid => Ok([0; 4]),
        // burn: (top, left, bottom, right); ONNX: (top, left, bottom, right) as well.
        PaddingConfig2d::Explicit(t, l, b, r) => Ok([*t, *l, *b, *r]),
        PaddingConfig2d::Same => Err(ExportError::Unsupported(format!(
            "{path}: `Same` padding (only explicit and valid padding are exported)"
        ))),
    }
}

impl Emitter {
    /// `[B, rest...]` as a runtime shape.
    fn batch_shape(&mut self, rest: &[usize]) -> Val {
        let r: Vec<i64> = rest.iter().map(|&v| v as i64).collect();
        let r = self.g.ints(&r);
        let b = self
            .batch
            .clone()
            .unwrap_or_else(|| unreachable!("set before use"));
        self.g.concat(&[&b, &r], 0)
    }

    fn normalize(&mut self, x: &Val, mean: [f64; 3], std: [f64; 3]) -> Val {
        let m = self
            .g
            .constant("pixel_mean", &[1, 3, 1, 1], &mean.map(|v| v as f32));
        let s = self
            .g
            .constant("pixel_std", &[1, 3, 1, 1], &std.map(|v| v as f32));
        let y = self.g.binary("Sub", x, &m);
        self.g.binary("Div", &y, &s)
    }

    /// A convolution (the model has folded its batch norm, if any, into it).
    fn conv(&mut self, x: &Val, conv: &Conv2d, path: &str) -> Result<Val, ExportError> {
        let ConvWeights {
            shape,
            weight,
            bias,
        } = conv_weights(conv, path)?;
        if x.shape[1] != shape[1] * conv.groups {
            return Err(ExportError::Unsupported(format!(
                "{path}: the convolution takes {} channels, its input has {}",
                shape[1] * conv.groups,
                x.shape[1]
            )));
        }
        let w = self.g.weight(&format!("{path}.weight"), &shape, weight);
        let b = bias.map(|b| self.g.weight(&format!("{path}.bias"), &[shape[0]], b));
        let p = pads(&conv.padding, path)?;
        Ok(self.g.conv(
            x,
            &w,
            b.as_ref(),
            conv.stride,
            p,
            conv.dilation,
            conv.groups,
        ))
    }

    fn relu(&mut self, x: &Val) -> Val {
        self.g.unary("Relu", x)
    }

    fn conv_bn_act(&mut self, x: &Val, m: &ConvBnAct, path: &str) -> Result<Val, ExportError> {
        let y = self.conv(x, &m.conv, &format!("{path}.conv"))?;
        Ok(self.activation(&y, m.activation))
    }

    fn activation(&mut self, y: &Val, a: Activation) -> Val {
        match a {
            Activation::Relu => self.relu(y),
            Activation::Relu6 => self.g.clip(y, 0.0, 6.0),
            Activation::Identity => y.clone(),
        }
    }

    fn backbone(&mut self, x: &Val, b: &Backbone) -> Result<Val, ExportError> {
        match b {
            Backbone::ResNet(n) => self.resnet(x, n),
            Backbone::MobileNetV2(n) => self.mobilenet(x, n),
            Backbone::Xception65(n) => self.xception(x, n),
        }
    }

    fn separable(
        &mut self,
        x: &Val,
        s: &model::backbone::SeparableConv,
        path: &str,
    ) -> Result<Val, ExportError> {
        let x = if s.relu_first {
            self.relu(x)
        } else {
            x.clone()
        };
        let y = self.conv_bn_act(&x, &s.depthwise, &format!("{path}.depthwise"))?;
        self.conv_bn_act(&y, &s.pointwise, &format!("{path}.pointwise"))
    }

    fn xception(&mut self, x: &Val, n: &model::backbone::Xception65) -> Result<Val, ExportError> {
        let p = "backbone";
        let y = self.conv_bn_act(x, &n.conv1, &format!("{p}.conv1"))?;
        let mut y = self.conv_bn_act(&y, &n.conv2, &format!("{p}.conv2"))?;
        for (i, block) in n.blocks.iter().enumerate() {
            let path = format!("{p}.blocks.{i}");
            let mut r = y.clone();
            for (k, sep) in block.sep.iter().enumerate() {
                r = self.separable(&r, sep, &format!("{path}.sep.{k}"))?;
            }
            y = match (&block.shortcut, block.identity) {
                (Some(c), _) => {
                    let s = self.conv_bn_act(&y, c, &format!("{path}.shortcut"))?;
                    self.g.binary("Add", &r, &s)
                }
                (None, true) => self.g.binary("Add", &r, &y),
                (None, false) => r,
            };
        }
        Ok(y)
    }

    fn max_pool(&mut self, x: &Val, p: &MaxPool2d, path: &str) -> Result<Val, ExportError> {
        let pad = pads(&p.padding, path)?;
        Ok(self
            .g
            .max_pool(x, p.kernel_size, p.stride, pad, p.dilation, p.ceil_mode))
    }

    fn resnet(&mut self, x: &Val, n: &ResNet) -> Result<Val, ExportError> {
        let p = "backbone";
        let y = self.conv(x, &n.conv1, &format!("{p}.conv1"))?;
        let y = self.relu(&y);
        let mut y = self.max_pool(&y, &n.maxpool, &format!("{p}.maxpool"))?;
        for (s, stage) in [&n.layer1, &n.layer2, &n.layer3, &n.layer4]
            .into_iter()
            .enumerate()
        {
            for (i, block) in stage.iter().enumerate() {
                let path = format!("{p}.layer{}.{i}", s + 1);
                y = match block {
                    ResBlock::Basic(b) => self.basic_block(&y, b, &path)?,
                    ResBlock::Bottleneck(b) => self.bottleneck(&y, b, &path)?,
                };
            }
        }
        Ok(y)
    }

    fn shortcut(
        &mut self,
        x: &Val,
        d: Option<&model::backbone::Downsample>,
        path: &str,
    ) -> Result<Val, ExportError> {
        match d {
            Some(d) => self.conv(x, &d.conv, &format!("{path}.downsample")),
            None => Ok(x.clone()),
        }
    }

    fn basic_block(&mut self, x: &Val, b: &BasicBlock, path: &str) -> Result<Val, ExportError> {
        let identity = self.shortcut(x, b.downsample.as_ref(), path)?;
        let y = self.conv(x, &b.conv1, &format!("{path}.conv1"))?;
        let y = self.relu(&y);
        let y = self.conv(&y, &b.conv2, &format!("{path}.conv2"))?;
        let y = self.g.binary("Add", &y, &identity);
        Ok(self.relu(&y))
    }

    fn bottleneck(&mut self, x: &Val, b: &Bottleneck, path: &str) -> Result<Val, ExportError> {
        let identity = self.shortcut(x, b.downsample.as_ref(), path)?;
        let y = self.conv(x, &b.conv1, &format!("{path}.conv1"))?;
        let y = self.relu(&y);
        let y = self.conv(&y, &b.conv2, &format!("{path}.conv2"))?;
        let y = self.relu(&y);
        let y = self.conv(&y, &b.conv3, &format!("{path}.conv3"))?;
        let y = self.g.binary("Add", &y, &identity);
        Ok(self.relu(&y))
    }

    fn mobilenet(&mut self, x: &Val, n: &MobileNetV2) -> Result<Val, ExportError> {
        let mut y = x.clone();
        for (i, layer) in n.features.iter().enumerate() {
            let path = format!("backbone.features.{i}");
            y = match layer {
                MobileNetLayer::Conv(c) => self.conv_bn_act(&y, c, &path)?,
                MobileNetLayer::InvertedResidual(b) => self.inverted_residual(&y, b, &path)?,
            };
        }
        Ok(y)
    }

    fn inverted_residual(
        &mut self,
        x: &Val,
        b: &InvertedResidual,
        path: &str,
    ) -> Result<Val, ExportError> {
        let h = match &b.expand {
            Some(e) => self.conv_bn_act(x, e, &format!("{path}.expand"))?,
            None => x.clone(),
        };
        let h = self.conv_bn_act(&h, &b.dw, &format!("{path}.dw"))?;
        let y = self.conv(&h, &b.project, &format!("{path}.project"))?;
        Ok(if b.use_residual {
            self.g.binary("Add", x, &y)
        } else {
            y
        })
    }

    fn deeplab(&mut self, x: &Val, head: &DeepLabHead) -> Result<Val, ExportError> {
        let y = self.aspp(x, &head.aspp)?;
        match head.output_stride {
            16 => Ok(y),
            8 => {
                let (h, w) = ((y.shape[2] / 2).max(1), (y.shape[3] / 2).max(1));
                let sizes = self.batch_shape(&[y.shape[1], h, w]);
                let to = vec![y.shape[0], y.shape[1], h, w];
                Ok(self.g.resize_bilinear(&y, &sizes, to))
            }
            os => Err(ExportError::Unsupported(format!(
                "head: output stride {os} (8 or 16)"
            ))),
        }
    }

    /// The model concatenates the spatial branches with the pooled one broadcast over the
    /// map and projects them by a 1 x 1 convolution; the graph applies the projection's
    /// columns of the pooled branch to the `[B, C, 1, 1]` pooled features and adds them,
    /// broadcast, to the projection of the spatial branches: the same sum without the
    /// `Expand` (tract's optimiser fails on an expanded uniform tensor fed to a
    /// convolution), and fewer FLOPs.
    fn aspp(&mut self, x: &Val, a: &Aspp) -> Result<Val, ExportError> {
        let p = "head.aspp";
        let pooled = self.g.reduce_mean(x, &[2, 3]);
        let pooled = self.conv_bn_act(&pooled, &a.pooling, &format!("{p}.pooling"))?;
        let mut branches = vec![self.conv_bn_act(x, &a.conv1x1, &format!("{p}.conv1x1"))?];
        for (i, atrous) in a.atrous.iter().enumerate() {
            branches.push(self.conv_bn_act(x, atrous, &format!("{p}.atrous.{i}"))?);
        }
        for (i, sep) in a.separable_atrous.iter().enumerate() {
            branches.push(self.separable(x, sep, &format!("{p}.separable_atrous.{i}"))?);
        }
        let refs: Vec<&Val> = branches.iter().collect();
        let cat = self.g.concat(&refs, 1);

        let path = format!("{p}.project.conv");
        let proj = &a.project.conv;
        let ConvWeights {
            shape,
            weight,
            bias,
        } = conv_weights(proj, &path)?;
        let [cout, cin, kh, kw] = shape;
        let (spatial, pooled_c) = (cat.shape[1], pooled.shape[1]);
        if (kh, kw) != (1, 1) || proj.groups != 1 || cin != spatial + pooled_c {
            return Err(ExportError::Unsupported(format!(
                "{path}: a {kh}x{kw} projection of {cin} channels (groups {}), expected 1x1 of {}",
                proj.groups,
                spatial + pooled_c
            )));
        }
        let columns = |from: usize, to: usize| -> Vec<f32> {
            (0..cout)
                .flat_map(|o| weight[o * cin + from..o * cin + to].iter().copied())
                .collect()
        };
        // The pooled branch's columns come first or last, as the model concatenates it.
        let (spatial_cols, pooled_cols) = if a.is_separable() {
            (columns(pooled_c, cin), columns(0, pooled_c))
        } else {
            (columns(0, spatial), columns(spatial, cin))
        };
        let ws = self.g.weight(
            &format!("{path}.weight[spatial]"),
            &[cout, spatial, 1, 1],
            spatial_cols,
        );
        let wp = self.g.weight(
            &format!("{path}.weight[pooled]"),
            &[cout, pooled_c, 1, 1],
            pooled_cols,
        );
        let b = bias.map(|b| self.g.weight(&format!("{path}.bias"), &[cout], b));
        let y = self
            .g
            .conv(&cat, &ws, b.as_ref(), [1, 1], [0; 4], [1, 1], 1);
        let yp = self.g.conv(&pooled, &wp, None, [1, 1], [0; 4], [1, 1], 1);
        let y = self.g.binary("Add", &y, &yp);
        Ok(self.activation(&y, a.project.activation))
    }

    /// `[B, d, h, w]` to tokens `[B, h w, d]`.
    fn tokens(&mut self, x: &Val) -> Val {
        let [d, h, w] = [x.shape[1], x.shape[2], x.shape[3]];
        let y = self.g.reshape(x, &[0, d as i64, (h * w) as i64]);
        self.g.transpose(&y, &[0, 2, 1])
    }

    /// The positional encoding `[B, d, h, w]` (see [`PositionEncoding`]).
    fn position(
        &mut self,
        pe: &PositionEncoding,
        [h, w]: [usize; 2],
        [img_h, img_w]: [usize; 2],
        intrinsics: &Val,
        height: &Val,
    ) -> Result<Val, ExportError> {
        let mut parts = Vec::with_capacity(2);
        if pe.image_channels > 0 {
            // The image encoding depends on the feature map's size only: burn computes it
            // once here and the graph holds it as a constant, broadcast to the batch.
            let image_only = PositionEncoding {
                bev_channels: 0,
                ..pe.clone()
            };
            let dev = Device::flex();
            let intr = Tensor::<2>::ones([1, 4], &dev);
            let ones = Tensor::<1>::ones([1], &dev);
            let (shape, data) = host(
                image_only.forward([h, w], [img_h, img_w], intr, ones),
                "image position encoding",
            )?;
            let c = self.g.constant("position.image", &shape, &data);
            let to = self.batch_shape(&shape[1..]);
            parts.push(self.g.expand(&c, &to, shape));
        }
        if pe.bev_channels > 0 {
            parts.push(self.bev_position(pe, [h, w], [img_h, img_w], intrinsics, height));
        }
        let refs: Vec<&Val> = parts.iter().collect();
        Ok(if refs.len() == 1 {
            parts[0].clone()
        } else {
            self.g.concat(&refs, 1)
        })
    }

    /// The BEV encoding, the same operations as the model's.
    fn bev_position(
        &mut self,
        pe: &PositionEncoding,
        [h, w]: [usize; 2],
        [img_h, img_w]: [usize; 2],
        intrinsics: &Val,
        height: &Val,
    ) -> Val {
        let g = &mut self.g;
        let f = pe.bev_channels / 2;
        let (sx, sy) = (
            (w as f64 / img_w as f64) as f32,
            (h as f64 / img_h as f64) as f32,
        );
        let col = |g: &mut Graph, i: usize, scale: f32| {
            let c = g.slice(intrinsics, 1, i, i + 1);
            let c = g.reshape(&c, &[-1, 1, 1]);
            let s = g.scalar(scale);
            g.binary("Mul", &c, &s)
        };
        let fx = col(g, 0, sx);
        let fy = col(g, 1, sy);
        let cx = col(g, 2, sx);
        let cy = col(g, 3, sy);
        let cam = match pe.fixed_camera_height {
            // [B, 1, 1] of the fixed height: 0 * fx + h keeps the batch axis.
            Some(v) => {
                let zero = g.scalar(0.0);
                let z = g.binary("Mul", &fx, &zero);
                let hv = g.scalar(v as f32);
                g.binary("Add", &z, &hv)
            }
            None => g.reshape(height, &[-1, 1, 1]),
        };
        if pe.cumulative {
            return cumulative_bev(g, pe, [h, w], &fx, &cx, &cy, &cam);
        }
        let (rows, cols) = cell_indices(g, [h, w]);
        let down = g.binary("Sub", &rows, &cy);
        let down = g.binary("Div", &down, &fy); // [B, h, 1]
        let across = g.binary("Sub", &cols, &cx);
        let across = g.binary("Div", &across, &fx); // [B, 1, w]
        let zero = g.scalar(0.0);
        let below = g.binary("Greater", &down, &zero);
        let one = g.scalar(1.0);
        let safe = g.select(&below, &down, &one);
        let z = g.binary("Div", &cam, &safe);
        let z_limit = g.scalar(pe.z_limit as f32);
        let z = g.binary("Min", &z, &z_limit); // [B, h, 1]
        let x = g.binary("Mul", &across, &z);
        let x = g.clip(&x, -pe.x_limit as f32, pe.x_limit as f32); // [B, h, w]
        let t_z = if pe.log {
            let z1 = g.binary("Add", &z, &one);
            let l = g.unary("Log", &z1);
            let d = g.scalar((1.0 + pe.z_limit).ln() as f32);
            g.binary("Div", &l, &d)
        } else {
            let d = g.scalar(pe.z_limit as f32);
            g.binary("Div", &z, &d)
        };
        let xl = g.scalar(pe.x_limit as f32);
        let t_x = g.binary("Add", &x, &xl);
        let xd = g.scalar((2.0 * pe.x_limit) as f32);
        let t_x = g.binary("Div", &t_x, &xd);
        let above = g.scalar(ABOVE_HORIZON as f32);
        let t_z = g.select(&below, &t_z, &above);
        let full = g.shape_of(&t_x);
        let t_z = g.expand(&t_z, &full, t_x.shape.clone());
        let t_x = g.select(&below, &t_x, &above);
        bev_sines(g, &t_z, &t_x, f, pe.temperature)
    }

    /// The decoder queries `[B, N + M, d]`: the right- or left-hand set per sample.
    fn queries(&mut self, net: &Stsu, left: &Val) -> Result<Val, ExportError> {
        let set = |a: &burn::nn::Embedding,
                   b: &burn::nn::Embedding,
                   what: &str|
         -> Result<(Vec<usize>, Vec<f32>), ExportError> {
            let (sa, mut da) = host(a.weight.val(), what)?;
            let (sb, db) = host(b.weight.val(), what)?;
            da.extend(db);
            Ok((vec![1, sa[0] + sb[0], sa[1]], da))
        };
        let (shape, right) = set(&net.query_embed, &net.object_embed, "query_embed")?;
        let (_, other) = set(
            &net.left_query_embed,
            &net.left_object_embed,
            "left_query_embed",
        )?;
        let right = self.g.weight("query_embed+object_embed", &shape, right);
        let other = self
            .g
            .weight("left_query_embed+left_object_embed", &shape, other);
        let l = self.g.reshape(left, &[-1, 1, 1]);
        Ok(self.g.select(&l, &other, &right))
    }

    fn linear(&mut self, x: &Val, l: &Linear, path: &str) -> Result<Val, ExportError> {
        let (shape, w) = host(l.weight.val(), path)?;
        let wv = self.g.weight(&format!("{path}.weight"), &shape, w);
        let y = self.g.matmul(x, &wv);
        Ok(match &l.bias {
            Some(b) => {
                let (bs, bd) = host(b.val(), path)?;
                let bv = self.g.weight(&format!("{path}.bias"), &bs, bd);
                self.g.binary("Add", &y, &bv)
            }
            None => y,
        })
    }

    fn layer_norm(&mut self, x: &Val, n: &LayerNorm, path: &str) -> Result<Val, ExportError> {
        let (gs, gd) = host(n.gamma.val(), path)?;
        let gamma = self.g.weight(&format!("{path}.gamma"), &gs, gd);
        let beta = match &n.beta {
            Some(b) => {
                let (bs, bd) = host(b.val(), path)?;
                Some(self.g.weight(&format!("{path}.beta"), &bs, bd))
            }
            None => None,
        };
        // burn keeps a LayerNorm's epsilon private; the model builds every one with
        // `LayerNormConfig`'s default (the parity tests pin this).
        let eps = LayerNormConfig::new(gs[0]).epsilon as f32;
        Ok(self.g.layer_norm(x, &gamma, beta.as_ref(), eps))
    }

    /// burn's `MultiHeadAttention::forward` without masks.
    fn attention(
        &mut self,
        q: &Val,
        k: &Val,
        v: &Val,
        m: &MultiHeadAttention,
        path: &str,
    ) -> Result<Val, ExportError> {
        if m.quiet_softmax {
            return Err(ExportError::Unsupported(format!("{path}: quiet softmax")));
        }
        let qh = self.linear(q, &m.query, &format!("{path}.query"))?;
        let kh = self.linear(k, &m.key, &format!("{path}.key"))?;
        let vh = self.linear(v, &m.value, &format!("{path}.value"))?;
        let ctx = match self.attention {
            AttentionOps::OrtFused => self.g.multi_head_attention(&qh, &kh, &vh, m.n_heads),
            AttentionOps::Portable => {
                let (nh, dk) = (m.n_heads as i64, m.d_k as i64);
                let (lq, lk) = (q.shape[1] as i64, k.shape[1] as i64);
                let qh = self.g.reshape(&qh, &[0, lq, nh, dk]);
                let qh = self.g.transpose(&qh, &[0, 2, 1, 3]);
                let kh = self.g.reshape(&kh, &[0, lk, nh, dk]);
                let kt = self.g.transpose(&kh, &[0, 2, 3, 1]);
                let vh = self.g.reshape(&vh, &[0, lk, nh, dk]);
                let vh = self.g.transpose(&vh, &[0, 2, 1, 3]);
                let scores = self.g.matmul(&qh, &kt);
                let scale = self.g.scalar((m.d_k as f32).sqrt());
                let scores = self.g.binary("Div", &scores, &scale);
                let weights = self.g.softmax_last(&scores);
                let ctx = self.g.matmul(&weights, &vh);
                let ctx = self.g.transpose(&ctx, &[0, 2, 1, 3]);
                self.g.reshape(&ctx, &[0, lq, m.d_model as i64])
            }
        };
        self.linear(&ctx, &m.output, &format!("{path}.output"))
    }

    fn feed_forward(
        &mut self,
        x: &Val,
        l1: &Linear,
        l2: &Linear,
        path: &str,
    ) -> Result<Val, ExportError> {
        let y = self.linear(x, l1, &format!("{path}.linear1"))?;
        let y = self.relu(&y);
        self.linear(&y, l2, &format!("{path}.linear2"))
    }

    fn encoder_layer(
        &mut self,
        src: &Val,
        pos: &Val,
        l: &TransformerEncoderLayer,
        path: &str,
    ) -> Result<Val, ExportError> {
        let qk = self.g.binary("Add", src, pos);
        let attn = self.attention(&qk, &qk, src, &l.self_attn, &format!("{path}.self_attn"))?;
        let x = self.g.binary("Add", src, &attn);
        let x = self.layer_norm(&x, &l.norm1, &format!("{path}.norm1"))?;
        let ff = self.feed_forward(&x, &l.linear1, &l.linear2, path)?;
        let x2 = self.g.binary("Add", &x, &ff);
        self.layer_norm(&x2, &l.norm2, &format!("{path}.norm2"))
    }

    fn decoder_layer(
        &mut self,
        tgt: &Val,
        query_pos: &Val,
        memory: &Val,
        pos: &Val,
        l: &TransformerDecoderLayer,
        path: &str,
    ) -> Result<Val, ExportError> {
        let q = self.g.binary("Add", tgt, query_pos);
        let attn = self.attention(&q, &q, tgt, &l.self_attn, &format!("{path}.self_attn"))?;
        let t = self.g.binary("Add", tgt, &attn);
        let t = self.layer_norm(&t, &l.norm1, &format!("{path}.norm1"))?;
        let q2 = self.g.binary("Add", &t, query_pos);
        let k2 = self.g.binary("Add", memory, pos);
        let cross = self.attention(
            &q2,
            &k2,
            memory,
            &l.multihead_attn,
            &format!("{path}.multihead_attn"),
        )?;
        let t2 = self.g.binary("Add", &t, &cross);
        let t2 = self.layer_norm(&t2, &l.norm2, &format!("{path}.norm2"))?;
        let ff = self.feed_forward(&t2, &l.linear1, &l.linear2, path)?;
        let t3 = self.g.binary("Add", &t2, &ff);
        self.layer_norm(&t3, &l.norm3, &format!("{path}.norm3"))
    }

    /// `Mlp::forward_from(start, x)`.
    fn mlp(&mut self, x: &Val, mlp: &Mlp, start: usize, path: &str) -> Result<Val, ExportError> {
        let last = mlp.layers.len().saturating_sub(1);
        let mut y = x.clone();
        for (i, layer) in mlp.layers.iter().enumerate().skip(start) {
            y = self.linear(&y, layer, &format!("{path}.layers.{i}"))?;
            if i < last {
                y = self.relu(&y);
            }
        }
        Ok(y)
    }

    /// `(logits, control, assoc_features, assoc_logits, endpoints if the head has them)`.
    fn lane_head(
        &mut self,
        hs: &Val,
        l: &LaneHead,
    ) -> Result<(Val, Val, Val, Val, Option<Val>), ExportError> {
        let p = "lane_head";
        let n = hs.shape[1] as i64;
        let logits = self.mlp(hs, &l.class_embed, 0, &format!("{p}.class_embed"))?;
        let control = self.mlp(hs, &l.control_embed, 0, &format!("{p}.control_embed"))?;
        let control = self.g.unary("Sigmoid", &control);
        let control = self
            .g
            .reshape(&control, &[0, n, l.num_control_points as i64, 2]);
        let features = self.mlp(hs, &l.assoc_embed, 0, &format!("{p}.assoc_embed"))?;
        // LaneHead::associate: the first classifier layer split into its halves.
        let first =
            l.assoc_classifier.layers.first().ok_or_else(|| {
                ExportError::Unsupported(format!("{p}.assoc_classifier: no layer"))
            })?;
        let (ws, wd) = host(first.weight.val(), p)?;
        let (delta, hidden) = (ws[0] / 2, ws[1]);
        if features.shape[2] != delta {
            return Err(ExportError::Unsupported(format!(
                "{p}.assoc_classifier takes 2 x {delta} inputs, the association features have {}",
                features.shape[2]
            )));
        }
        let path = format!("{p}.assoc_classifier.layers.0");
        let wa = self.g.weight(
            &format!("{path}.weight[from]"),
            &[delta, hidden],
            wd[..delta * hidden].to_vec(),
        );
        let wb = self.g.weight(
            &format!("{path}.weight[to]"),
            &[delta, hidden],
            wd[delta * hidden..].to_vec(),
        );
        let from = self.g.matmul(&features, &wa);
        let to = self.g.matmul(&features, &wb);
        let from = self.g.unsqueeze(&from, 2);
        let to = self.g.unsqueeze(&to, 1);
        let mut pre = self.g.binary("Add", &from, &to); // [B, N, N, hidden]
        if let Some(b) = &first.bias {
            let (bs, bd) = host(b.val(), &path)?;
            let bv = self.g.weight(&format!("{path}.bias"), &bs, bd);
            pre = self.g.binary("Add", &pre, &bv);
        }
        let out = if l.assoc_classifier.layers.len() > 1 {
            let r = self.relu(&pre);
            self.mlp(&r, &l.assoc_classifier, 1, &format!("{p}.assoc_classifier"))?
        } else {
            pre
        };
        let assoc = self.g.reshape(&out, &[0, n, n]);
        let endpoints = match &l.endpoint_embed {
            Some(mlp) => {
                let e = self.mlp(hs, mlp, 0, &format!("{p}.endpoint_embed"))?;
                let e = self.g.unary("Sigmoid", &e);
                Some(self.g.reshape(&e, &[0, n, 2, 2]))
            }
            None => None,
        };
        Ok((logits, control, features, assoc, endpoints))
    }

    /// `(logits, boxes)`.
    fn object_head(&mut self, hs: &Val, o: &ObjectHead) -> Result<(Val, Val), ExportError> {
        let p = "object_head";
        let logits = self.mlp(hs, &o.class_embed, 0, &format!("{p}.class_embed"))?;
        let bbox = self.mlp(hs, &o.bbox_embed, 0, &format!("{p}.bbox_embed"))?;
        let bbox = self.g.unary("Sigmoid", &bbox);
        let angle = self.mlp(hs, &o.angle_embed, 0, &format!("{p}.angle_embed"))?;
        let angle = self.g.unary("Sigmoid", &angle);
        let pi = self.g.scalar(PI as f32);
        let angle = self.g.binary("Mul", &angle, &pi);
        Ok((logits, self.g.concat(&[&bbox, &angle], 2)))
    }
}

/// The reference code's cumulative BEV encoding, the same operations as
/// `PositionEncoding`'s (`model::position`, `ReferenceSplit`); the sums over rows and
/// columns are products with constant triangular matrices of ones.
fn cumulative_bev(
    g: &mut Graph,
    pe: &PositionEncoding,
    [h, w]: [usize; 2],
    fx: &Val,
    cx: &Val,
    cy: &Val,
    cam: &Val,
) -> Val {
    let f = pe.bev_channels / 2;
    let (rows, cols) = cell_indices(g, [h, w]);
    let num = g.binary("Mul", cam, fx);
    let den = g.binary("Sub", &rows, cy);
    let tenth = g.scalar(0.1);
    let den = g.binary("Add", &den, &tenth);
    let z = g.binary("Div", &num, &den); // [B, h, 1]
    let zc = g.binary("Mul", &z, &cols);
    let cz = g.binary("Mul", cx, &z);
    let x = g.binary("Sub", &zc, &cz);
    let x = g.binary("Div", &x, fx); // [B, h, w]
    let zero = g.scalar(0.0);
    let zl = g.scalar(pe.z_limit as f32);
    let neg = g.binary("Less", &z, &zero);
    let far = g.binary("Greater", &z, &zl);
    let removed = g.binary("Or", &neg, &far); // [B, h, 1]
    let one = g.scalar(1.0);
    let two = g.scalar(2.0);
    let a = g.clip(&z, -pe.z_limit as f32, pe.z_limit as f32);
    let a = g.binary("Div", &a, &zl);
    let a = g.binary("Add", &a, &two);
    let a = g.select(&removed, &one, &a);
    let a = g.unary("Log", &a); // [B, h, 1]
    let xl = g.scalar(pe.x_limit as f32);
    let c = g.clip(&x, -pe.x_limit as f32, pe.x_limit as f32);
    let c = g.binary("Div", &c, &xl);
    let c = g.binary("Add", &c, &two);
    let c = g.select(&removed, &one, &c);
    let c = g.unary("Log", &c); // [B, h, w]
    // down[r] = sum over r' >= r of a[r']: U a with U[r, r'] = 1 for r' >= r.
    let upper: Vec<f32> = (0..h)
        .flat_map(|r| (0..h).map(move |q| if q >= r { 1.0 } else { 0.0 }))
        .collect();
    let upper = g.constant("position.suffix_sum", &[h, h], &upper);
    let down = g.matmul(&upper, &a); // [B, h, 1]
    let first = g.slice(&down, 1, 0, 1);
    let eps = g.scalar(1e-6);
    let first = g.binary("Add", &first, &eps);
    let down = g.binary("Div", &down, &first);
    // across[c] = sum over c' <= c of b[c']: b L with L[c', c] = 1 for c' <= c.
    let lower: Vec<f32> = (0..w)
        .flat_map(|q| (0..w).map(move |col| if q <= col { 1.0 } else { 0.0 }))
        .collect();
    let lower = g.constant("position.prefix_sum", &[w, w], &lower);
    let across = g.matmul(&c, &lower); // [B, h, w]
    let last = g.slice(&across, 2, w - 1, w);
    let last = g.binary("Add", &last, &eps);
    let across = g.binary("Div", &across, &last);
    let full = g.shape_of(&across);
    let down = g.expand(&down, &full, across.shape.clone());
    let removed = g.expand(&removed, &full, across.shape.clone());
    let down = g.select(&removed, &one, &down);
    let across = g.select(&removed, &one, &across);
    bev_sines(g, &down, &across, f, pe.temperature)
}

/// The BEV encoding's channels from its normalised coordinates `[B, h, w]`: both times
/// `2 pi`, sine-encoded into `f` channels each, depth first.
fn bev_sines(g: &mut Graph, t_z: &Val, t_x: &Val, f: usize, temperature: f64) -> Val {
    let two_pi = g.scalar((2.0 * PI) as f32);
    let t_z = g.binary("Mul", t_z, &two_pi);
    let t_x = g.binary("Mul", t_x, &two_pi);
    let ez = sine_encode(g, &t_z, f, temperature);
    let ex = sine_encode(g, &t_x, f, temperature);
    g.concat(&[&ez, &ex], 1)
}

/// The row and column indices of a `h x w` map as constants `[1, h, 1]` and `[1, 1, w]`.
fn cell_indices(g: &mut Graph, [h, w]: [usize; 2]) -> (Val, Val) {
    let rows: Vec<f32> = (0..h).map(|v| v as f32).collect();
    let cols: Vec<f32> = (0..w).map(|v| v as f32).collect();
    (
        g.constant("position.rows", &[1, h, 1], &rows),
        g.constant("position.cols", &[1, 1, w], &cols),
    )
}

/// The model's sine encoding of `t [B, h, w]` into `[B, f, h, w]`: channel `2k` is
/// `sin(t / T^(2k / f))`, `2k + 1` the cosine.
fn sine_encode(g: &mut Graph, t: &Val, f: usize, temperature: f64) -> Val {
    let inv: Vec<f32> = (0..f)
        .map(|i| (1.0 / temperature.powf((2 * (i / 2)) as f64 / f as f64)) as f32)
        .collect();
    let odd: Vec<bool> = (0..f).map(|i| i % 2 == 1).collect();
    let inv = g.constant("position.inv_freq", &[1, f, 1, 1], &inv);
    let odd = g.bools(&[1, f, 1, 1], &odd);
    let t4 = g.unsqueeze(t, 1);
    let arg = g.binary("Mul", &t4, &inv);
    let s = g.unary("Sin", &arg);
    let c = g.unary("Cos", &arg);
    g.select(&odd, &c, &s)
}

/// A one-operator model `c = a x b` (`a [n, n]` the input `"a"`, `b` a constant `[n, n]`,
/// output `"c"`): the f32 GEMM whose speed is the peak an engine can reach on this
/// machine ([`GraphStats::flops`] = `2 n^3`).
pub fn matmul_model(n: usize) -> ModelProto {
    let mut g = Graph::default();
    let a = Val {
        name: "a".to_owned(),
        shape: vec![n, n],
    };
    let data: Vec<f32> = (0..n * n).map(|i| ((i % 7) as f32 - 3.0) * 0.01).collect();
    let b = g.weight("b", &[n, n], data);
    let c = g.matmul(&a, &b);
    let float = data_type::FLOAT;
    let inputs = vec![value_info("a", float, &[Some(n), Some(n)], "left operand")];
    let outputs = vec![(c, value_info("c", float, &[Some(n), Some(n)], "product"))];
    let (graph, _) = g.finish("gemm", inputs, outputs);
    ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("bevgraph".to_owned()),
        graph: Some(graph),
        ..ModelProto::default()
    }
}
