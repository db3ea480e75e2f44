//! [`StsuConfig`]: the whole network's configuration, its presets and its validation.

use std::fmt;

use burn::prelude::*;

use crate::backbone::{
    BackboneConfig, BlockKind, MobileNetV2Config, ResNetConfig, Xception65Config,
};
use crate::head::{AsppConfig, DeepLabHeadConfig};
use crate::heads::{LaneHeadConfig, ObjectHeadConfig};
use crate::position::{PositionEncodingConfig, PositionEncodingKind};
use crate::postprocess::PostProcessConfig;
use crate::transformer::TransformerConfig;

/// The names [`StsuConfig::preset`] knows.
pub const PRESETS: [&str; 4] = ["tiny", "small", "large", "stsu-reference"];

/// Settings added to [`StsuConfig`] after checkpoints were first written, as
/// `(path of the object, field, JSON value)`: the value gives the behaviour from before the
/// setting existed. [`StsuConfig::read_stored`] fills them in.
pub const CONFIG_ADDITIONS: [(&str, &str, &str); 6] = [
    ("head.aspp", "separable", "false"),
    ("position", "fixed_camera_height", "null"),
    ("lane_head", "num_logits", "2"),
    ("lane_head", "endpoints", "false"),
    ("postprocess", "reference_boxes", "false"),
    ("", "input_resize", "\"Triangle\""),
];

/// The JSON `text` of a config with every setting of `additions` that it lacks filled in
/// (`(path of the object, field, JSON value)`, as [`CONFIG_ADDITIONS`]); text that is not
/// JSON is returned as it is, for the config reader's own error.
pub(crate) fn with_additions(text: &[u8], additions: &[(&str, &str, &str)]) -> Vec<u8> {
    let Ok(mut value) = serde_json::from_slice::<serde_json::Value>(text) else {
        return text.to_vec();
    };
    for (path, field, default) in additions {
        if let Some(object) = value
            .pointer_mut(&json_pointer(path))
            .and_then(|n| n.as_object_mut())
        {
            object
                .entry(*field)
                .or_insert_with(|| serde_json::from_str(default).unwrap_or_default());
        }
    }
    value.to_string().into_bytes()
}

/// A dotted path of [`CONFIG_ADDITIONS`] (`""` the top level) as a JSON pointer.
fn json_pointer(path: &str) -> String {
    path.split('.')
        .filter(|p| !p.is_empty())
        .map(|p| format!("/{p}"))
        .collect()
}

/// How an image of another size is brought to the network's input size.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum InputResize {
    /// `image`'s triangle (bilinear, antialiased when shrinking) filter on 8-bit pixels:
    /// what our presets are trained with.
    Triangle,
    /// OpenCV's `cv2.resize(..., INTER_LINEAR)` on float pixels (half-pixel centres, no
    /// antialiasing, no rounding to 8 bits): what the STSU reference code feeds its
    /// network.
    OpencvBilinear,
}

/// The largest sizes [`StsuConfig::validate`] accepts: far above the paper's network
/// (`d_model` 256, 100 queries, 3 control points, a 448 x 800 input) and any preset, low
/// enough that a malformed config is refused before it allocates gigabytes.
pub const SIZE_LIMITS: SizeLimits = SizeLimits {
    width: 4096.0,
    layers: 64.0,
    queries: 1000.0,
    control_points: 64.0,
    input_side: 4096.0,
    backbone_width: 512.0,
    width_mult: 8.0,
    transformer_params: 5e8,
};

/// See [`SIZE_LIMITS`].
#[derive(Clone, Copy, Debug)]
pub struct SizeLimits {
    /// Channels of a layer: `d_model`, ASPP channels, head widths (`d_ff`: 4 times this).
    pub width: f64,
    /// Layers of a stack, attention heads, blocks per ResNet stage.
    pub layers: f64,
    /// Centerline or object queries, classes.
    pub queries: f64,
    /// Bezier control points per centerline.
    pub control_points: f64,
    /// Input image side and ASPP rates (pixels).
    pub input_side: f64,
    /// ResNet base width (torchvision's is 64).
    pub backbone_width: f64,
    /// MobileNetV2 width multiplier.
    pub width_mult: f64,
    /// Weights of the transformer (encoder plus decoder).
    pub transformer_params: f64,
}

/// Why a configuration cannot be built.
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigError {
    /// [`StsuConfig::preset`] got a name it does not know.
    UnknownPreset(String),
    /// A setting is out of range; the message names it.
    Invalid(String),
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::UnknownPreset(name) => write!(
                f,
                "unknown model preset {name:?} (known: {})",
                PRESETS.join(", ")
            ),
            ConfigError::Invalid(msg) => f.write_str(msg),
        }
    }
}

impl std::error::Error for ConfigError {}

/// The configuration of the [`crate::Stsu`] network, one sub-config per component.
///
/// Presets: [`StsuConfig::tiny`] (tests), [`StsuConfig::small`] (the paper's 2 / 3 layer
/// transformer), [`StsuConfig::large`] (4 / 4, the paper's final model). The paper's
/// backbone is DeepLab v3+ on Xception-65 pretrained on Cityscapes, which we do not have:
/// `small` and `large` use MobileNetV2 (width 1.0, output stride 16), whose ImageNet
/// weights ship in a PyPI wheel (docs/model.md §5); any other [`BackboneConfig`] can be set.
/// Saved next to a checkpoint as JSON (burn's `Config::save`), it rebuilds exactly the
/// trained model.
#[derive(Config, Debug)]
pub struct StsuConfig {
    /// The image backbone.
    pub backbone: BackboneConfig,
    /// The ASPP head.
    #[config(default = "DeepLabHeadConfig::new()")]
    pub head: DeepLabHeadConfig,
    /// The positional encoding (default: split with log depth).
    #[config(default = "PositionEncodingConfig::new()")]
    pub position: PositionEncodingConfig,
    /// The transformer; its `d_model` is the width of everything after the head.
    #[config(default = "TransformerConfig::new()")]
    pub transformer: TransformerConfig,
    /// Centerline queries per traffic side (100 in the paper).
    #[config(default = 100)]
    pub num_lane_queries: usize,
    /// Object queries per traffic side (100 in the paper).
    #[config(default = 100)]
    pub num_object_queries: usize,
    /// The lane branch.
    #[config(default = "LaneHeadConfig::new()")]
    pub lane_head: LaneHeadConfig,
    /// The object branch.
    #[config(default = "ObjectHeadConfig::new()")]
    pub object_head: ObjectHeadConfig,
    /// Object class names in class-index order (default: the paper's six,
    /// `scene::ClassList::paper()`); the network predicts one more, "no object".
    #[config(default = "paper_classes()")]
    pub classes: Vec<String>,
    /// Input image size `[H, W]` the model is trained and run at (images of another size are
    /// resized by the caller, intrinsics scaled alike).
    #[config(default = "[448, 800]")]
    pub input_size: [usize; 2],
    /// Per-channel mean of the `[0, 1]` RGB input (ImageNet's, as the pretrained weights).
    #[config(default = "[0.485, 0.456, 0.406]")]
    pub pixel_mean: [f64; 3],
    /// Per-channel standard deviation of the input (ImageNet's).
    #[config(default = "[0.229, 0.224, 0.225]")]
    pub pixel_std: [f64; 3],
    /// Run the heads on every decoder layer, for DETR's auxiliary losses.
    #[config(default = true)]
    pub aux_loss: bool,
    /// Post-processing thresholds and the BEV region.
    #[config(default = "PostProcessConfig::new()")]
    pub postprocess: PostProcessConfig,
    /// How images of another size are resized to `input_size`.
    #[config(default = "InputResize::Triangle")]
    pub input_resize: InputResize,
}

fn paper_classes() -> Vec<String> {
    scene::ClassList::paper().names().to_vec()
}

impl StsuConfig {
    /// A network small enough for unit tests: a ResNet-ish backbone (basic blocks
    /// `[1, 1, 1, 1]`, width 8), ASPP of 32 channels, `d_model` 32, 1 / 1 transformer layers,
    /// 8 + 8 queries, 64 x 112 input (4 x 7 tokens).
    pub fn tiny() -> Self {
        let backbone = ResNetConfig::new(BlockKind::Basic, [1, 1, 1, 1]).with_width(8);
        Self::new(BackboneConfig::ResNet(backbone))
            .with_head(DeepLabHeadConfig::new().with_aspp(AsppConfig::new().with_channels(32)))
            .with_transformer(
                TransformerConfig::new()
                    .with_d_model(32)
                    .with_d_ff(64)
                    .with_num_encoder_layers(1)
                    .with_num_decoder_layers(1),
            )
            .with_num_lane_queries(8)
            .with_num_object_queries(8)
            .with_lane_head(
                LaneHeadConfig::new()
                    .with_hidden(32)
                    .with_assoc_dim(16)
                    .with_assoc_hidden(32)
                    .with_classifier_hidden(16),
            )
            .with_object_head(ObjectHeadConfig::new().with_hidden(32))
            .with_input_size([64, 112])
    }

    /// The paper's small model: 2 encoder / 3 decoder layers, d_model 256, 4 heads, FFN 512,
    /// 100 + 100 queries, split + log positional encoding, 448 x 800 input; MobileNetV2
    /// backbone at output stride 16.
    pub fn small() -> Self {
        Self::new(BackboneConfig::MobileNetV2(MobileNetV2Config::new()))
            .with_transformer(TransformerConfig::small())
    }

    /// The paper's final (large) model: as [`StsuConfig::small`] with 4 / 4 layers.
    pub fn large() -> Self {
        Self::small().with_transformer(TransformerConfig::large())
    }

    /// The STSU reference code's published network (`transformer.pth`, docs/model.md §4),
    /// exactly as it runs, for `bevgraph import stsu`: Xception-65 at output stride 8, its
    /// separable ASPP (halved to stride 16), `input_proj`, the reference split positional
    /// encoding with the camera height fixed at 1.7 m, the 4 / 4 layer transformer
    /// (`d_model` 256, 4 heads, FFN 512), 100 + 100 queries per traffic side, its heads
    /// (3-layer MLPs of width 256; 3 detection logits, an endpoint head, 128 association
    /// features), its eight nuScenes classes, its input (OpenCV bilinear resize to 800 x 448,
    /// `x / 255 * 2 - 1`) and its post-processing thresholds (lanes above 0.3, objects at
    /// 0.3 or more, its box parameters).
    pub fn stsu_reference() -> Self {
        Self::new(BackboneConfig::Xception65(Xception65Config::new()))
            .with_head(
                DeepLabHeadConfig::new()
                    .with_aspp(AsppConfig::new().with_separable(true).with_dropout(0.0)),
            )
            .with_position(
                PositionEncodingConfig::new()
                    .with_kind(PositionEncodingKind::ReferenceSplit)
                    .with_fixed_camera_height(Some(1.7)),
            )
            .with_transformer(TransformerConfig::large())
            .with_lane_head(
                LaneHeadConfig::new()
                    .with_hidden(256)
                    .with_num_layers(3)
                    .with_assoc_dim(128)
                    .with_assoc_hidden(256)
                    .with_assoc_layers(3)
                    .with_classifier_hidden(256)
                    .with_classifier_layers(3)
                    .with_num_logits(3)
                    .with_endpoints(true),
            )
            .with_object_head(ObjectHeadConfig::new().with_hidden(256).with_num_layers(3))
            .with_classes(scene::ClassList::nuscenes_reference().names().to_vec())
            .with_pixel_mean([0.5; 3])
            .with_pixel_std([0.5; 3])
            .with_aux_loss(false)
            .with_postprocess(
                PostProcessConfig::new()
                    .with_lane_emit_threshold(0.3)
                    .with_object_emit_threshold(0.3)
                    .with_reference_boxes(true),
            )
            .with_input_resize(InputResize::OpencvBilinear)
    }

    /// The [`StsuConfig::stsu_reference`] layout (Xception-65, the separable ASPP, the
    /// reference split encoding at a fixed 1.7 m, 3 lane logits, the endpoint head, the
    /// reference's box convention and input) narrowed for tests: channels / 16, `d_model`
    /// 32, 1 + 1 layers, 8 + 8 queries, a 64 x 112 input.
    pub fn tiny_reference() -> Self {
        let mut cfg = Self::stsu_reference();
        cfg.backbone = BackboneConfig::Xception65(Xception65Config::new().with_width_divisor(16));
        cfg.head.aspp.channels = 32;
        cfg.transformer = cfg
            .transformer
            .with_d_model(32)
            .with_d_ff(64)
            .with_num_encoder_layers(1)
            .with_num_decoder_layers(1);
        cfg.num_lane_queries = 8;
        cfg.num_object_queries = 8;
        cfg.lane_head = cfg
            .lane_head
            .with_hidden(32)
            .with_assoc_dim(16)
            .with_assoc_hidden(32)
            .with_classifier_hidden(32);
        cfg.object_head = cfg.object_head.with_hidden(32);
        cfg.input_size = [64, 112];
        cfg
    }

    /// Reads a config written by any bevgraph version, keeping the keys of `text` no
    /// setting reads (dotted paths under `prefix`: a misspelt setting, or one of a newer
    /// bevgraph) for the caller to refuse or report. Settings added since an older file was
    /// written are filled in with the values that reproduce the older behaviour
    /// ([`CONFIG_ADDITIONS`]); every other field must be present. Not validated.
    ///
    /// # Errors
    /// The message of a text that is not JSON or not a config of this shape (its field
    /// path, line and column where the JSON reader gives them).
    pub fn load_compatible_reporting_unknown(
        text: &[u8],
        prefix: &str,
    ) -> (Result<Self, scene::JsonError>, Vec<String>) {
        scene::json::from_slice_reporting_unknown(&with_additions(text, &CONFIG_ADDITIONS), prefix)
    }

    /// A stored config as every reader of one takes it (a checkpoint's `config.json`, an
    /// ONNX file's metadata): [`StsuConfig::load_compatible_reporting_unknown`], settings
    /// this bevgraph does not know refused by name, then [`StsuConfig::validate`] (so a
    /// hostile file's sizes are refused before anything is built).
    ///
    /// # Errors
    /// The message: not UTF-8, not JSON or not a config (with its field, line and column),
    /// unknown settings (listed), or the first invalid setting.
    pub fn read_stored(text: &[u8]) -> Result<Self, String> {
        if std::str::from_utf8(text).is_err() {
            return Err("not UTF-8 text".into());
        }
        let (config, unknown) = Self::load_compatible_reporting_unknown(text, "");
        if !unknown.is_empty() {
            return Err(format!(
                "settings this bevgraph does not know: {} (a model of a newer bevgraph, or an edited config?)",
                unknown.join(", ")
            ));
        }
        let config = config.map_err(|e| e.to_string())?;
        config.validate().map_err(|e| e.to_string())?;
        Ok(config)
    }

    /// The preset called `name` (one of [`PRESETS`]).
    ///
    /// # Errors
    /// [`ConfigError::UnknownPreset`] for any other name.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "small" => Ok(Self::small()),
            "large" => Ok(Self::large()),
            "stsu-reference" => Ok(Self::stsu_reference()),
            _ => Err(ConfigError::UnknownPreset(name.to_owned())),
        }
    }

    /// The class list of [`StsuConfig::classes`].
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an empty, padded or repeated name.
    pub fn class_list(&self) -> Result<scene::ClassList, ConfigError> {
        scene::ClassList::new(self.classes.clone())
            .map_err(|e| ConfigError::Invalid(format!("classes: {e}")))
    }

    /// Refuses sizes no network of this kind has (see [`SIZE_LIMITS`]), before anything
    /// is allocated: a malformed or hostile `config.json` asking for, say, `d_model` 10^6
    /// or 10^5 queries gets a message naming the setting instead of exhausting memory.
    fn check_sizes(&self) -> Result<(), ConfigError> {
        let t = &self.transformer;
        let (l, o) = (&self.lane_head, &self.object_head);
        let mut sizes: Vec<(&str, f64, f64)> = vec![
            ("transformer.d_model", t.d_model as f64, SIZE_LIMITS.width),
            ("transformer.d_ff", t.d_ff as f64, 4.0 * SIZE_LIMITS.width),
            ("transformer.n_heads", t.n_heads as f64, SIZE_LIMITS.layers),
            (
                "transformer.num_encoder_layers",
                t.num_encoder_layers as f64,
                SIZE_LIMITS.layers,
            ),
            (
                "transformer.num_decoder_layers",
                t.num_decoder_layers as f64,
                SIZE_LIMITS.layers,
            ),
            (
                "num_lane_queries",
                self.num_lane_queries as f64,
                SIZE_LIMITS.queries,
            ),
            (
                "num_object_queries",
                self.num_object_queries as f64,
                SIZE_LIMITS.queries,
            ),
            (
                "head.aspp.channels",
                self.head.aspp.channels as f64,
                SIZE_LIMITS.width,
            ),
            (
                "lane_head.num_control_points",
                l.num_control_points as f64,
                SIZE_LIMITS.control_points,
            ),
            ("lane_head.hidden", l.hidden as f64, SIZE_LIMITS.width),
            (
                "lane_head.num_layers",
                l.num_layers as f64,
                SIZE_LIMITS.layers,
            ),
            ("lane_head.assoc_dim", l.assoc_dim as f64, SIZE_LIMITS.width),
            (
                "lane_head.assoc_hidden",
                l.assoc_hidden as f64,
                SIZE_LIMITS.width,
            ),
            (
                "lane_head.assoc_layers",
                l.assoc_layers as f64,
                SIZE_LIMITS.layers,
            ),
            (
                "lane_head.classifier_hidden",
                l.classifier_hidden as f64,
                SIZE_LIMITS.width,
            ),
            (
                "lane_head.classifier_layers",
                l.classifier_layers as f64,
                SIZE_LIMITS.layers,
            ),
            ("object_head.hidden", o.hidden as f64, SIZE_LIMITS.width),
            (
                "object_head.num_layers",
                o.num_layers as f64,
                SIZE_LIMITS.layers,
            ),
            ("classes", self.classes.len() as f64, SIZE_LIMITS.queries),
            (
                "input_size[0]",
                self.input_size[0] as f64,
                SIZE_LIMITS.input_side,
            ),
            (
                "input_size[1]",
                self.input_size[1] as f64,
                SIZE_LIMITS.input_side,
            ),
        ];
        for (k, &rate) in self.head.aspp.rates.iter().enumerate() {
            sizes.push((
                [
                    "head.aspp.rates[0]",
                    "head.aspp.rates[1]",
                    "head.aspp.rates[2]",
                ][k],
                rate as f64,
                SIZE_LIMITS.input_side,
            ));
        }
        match &self.backbone {
            BackboneConfig::ResNet(r) => {
                sizes.push(("backbone.width", r.width as f64, SIZE_LIMITS.backbone_width));
                for (k, &n) in r.layers.iter().enumerate() {
                    let name = [
                        "backbone.layers[0]",
                        "backbone.layers[1]",
                        "backbone.layers[2]",
                        "backbone.layers[3]",
                    ][k];
                    sizes.push((name, n as f64, SIZE_LIMITS.layers));
                }
            }
            BackboneConfig::MobileNetV2(m) => {
                sizes.push(("backbone.width_mult", m.width_mult, SIZE_LIMITS.width_mult));
            }
            BackboneConfig::Xception65(_) => {}
        }
        for (name, value, max) in sizes {
            // A NaN width multiplier is refused too (it is not <= max).
            if value.partial_cmp(&max).is_none_or(|o| o.is_gt()) {
                return Err(ConfigError::Invalid(format!(
                    "{name} is {value}, at most {max} is accepted (a size limit of bevgraph: no network of this kind is that large)"
                )));
            }
        }
        // The transformer's weights, the largest part when d_model is: each encoder layer
        // holds 4 d^2 + 2 d d_ff, each decoder layer 8 d^2 + 2 d d_ff (attention, feed-forward).
        let (d, ff) = (t.d_model as f64, t.d_ff as f64);
        let transformer = t.num_encoder_layers as f64 * (4.0 * d * d + 2.0 * d * ff)
            + t.num_decoder_layers as f64 * (8.0 * d * d + 2.0 * d * ff);
        if transformer > SIZE_LIMITS.transformer_params {
            return Err(ConfigError::Invalid(format!(
                "the transformer would hold {transformer:.3e} weights (d_model {}, d_ff {}, {} encoder and {} decoder layers), at most {:.0e} are accepted",
                t.d_model,
                t.d_ff,
                t.num_encoder_layers,
                t.num_decoder_layers,
                SIZE_LIMITS.transformer_params
            )));
        }
        Ok(())
    }

    /// Checks every setting that [`StsuConfig::init`] would otherwise panic on.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first bad setting.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_sizes()?;
        let bad = |msg: String| Err(ConfigError::Invalid(msg));
        let os = self.backbone.output_stride();
        if !matches!(os, 8 | 16) {
            return bad(format!("backbone output stride must be 8 or 16, got {os}"));
        }
        match &self.backbone {
            BackboneConfig::ResNet(r) => {
                if r.layers.contains(&0) || r.width == 0 {
                    return bad(format!(
                        "ResNet needs a positive width and a block in every stage, got width {} and layers {:?}",
                        r.width, r.layers
                    ));
                }
            }
            BackboneConfig::MobileNetV2(m) => {
                if !(m.width_mult > 0.0 && m.width_mult.is_finite()) {
                    return bad(format!(
                        "MobileNetV2 width must be positive, got {}",
                        m.width_mult
                    ));
                }
            }
            BackboneConfig::Xception65(x) => {
                if x.width_divisor == 0 || 32 % x.width_divisor != 0 {
                    return bad(format!(
                        "Xception-65 width_divisor must divide 32, got {}",
                        x.width_divisor
                    ));
                }
            }
        }
        if self.head.aspp.channels == 0 || self.head.aspp.rates.contains(&0) {
            return bad(format!(
                "ASPP needs channels > 0 and rates > 0, got {} and {:?}",
                self.head.aspp.channels, self.head.aspp.rates
            ));
        }
        let t = &self.transformer;
        if t.n_heads == 0 || !t.d_model.is_multiple_of(t.n_heads) {
            return bad(format!(
                "transformer d_model ({}) must be divisible by n_heads ({})",
                t.d_model, t.n_heads
            ));
        }
        let m = self.position.channel_multiple();
        if t.d_model == 0 || !t.d_model.is_multiple_of(m) {
            return bad(format!(
                "the {:?} positional encoding needs d_model divisible by {m}, got {}",
                self.position.kind, t.d_model
            ));
        }
        if t.num_decoder_layers == 0 || t.d_ff == 0 {
            return bad("transformer needs a decoder layer and d_ff > 0".to_owned());
        }
        if !(0.0..1.0).contains(&t.dropout) || !(0.0..1.0).contains(&self.head.aspp.dropout) {
            return bad("dropout must be in [0, 1)".to_owned());
        }
        if self.num_lane_queries == 0 || self.num_object_queries == 0 {
            return bad(format!(
                "query counts must be positive, got {} centerline and {} object queries",
                self.num_lane_queries, self.num_object_queries
            ));
        }
        let l = &self.lane_head;
        if l.num_control_points < 2
            || l.assoc_dim == 0
            || l.num_layers == 0
            || l.assoc_layers == 0
            || l.classifier_layers == 0
            || self.object_head.num_layers == 0
        {
            return bad(
                "heads need at least 2 control points, assoc_dim > 0 and at least one layer per MLP"
                    .to_owned(),
            );
        }
        if !matches!(l.num_logits, 2 | 3) {
            return bad(format!(
                "lane_head.num_logits must be 2 or 3, got {}",
                l.num_logits
            ));
        }
        if self.input_size.contains(&0) {
            return bad(format!(
                "input size must be positive, got {:?}",
                self.input_size
            ));
        }
        if !self.pixel_std.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad(format!(
                "pixel_std must be positive, got {:?}",
                self.pixel_std
            ));
        }
        self.class_list()?;
        self.postprocess.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_unknown_names_fail() {
        for name in PRESETS {
            let cfg = StsuConfig::preset(name).expect("known preset");
            assert_eq!(cfg.validate(), Ok(()), "{name}");
        }
        let err = StsuConfig::preset("huge").expect_err("unknown");
        assert_eq!(
            err.to_string(),
            "unknown model preset \"huge\" (known: tiny, small, large, stsu-reference)"
        );
        assert_eq!(StsuConfig::large().transformer.num_encoder_layers, 4);
        assert_eq!(StsuConfig::small().transformer.num_decoder_layers, 3);
    }

    #[test]
    fn configs_written_before_a_setting_existed_still_load() {
        let cfg = StsuConfig::tiny();
        let mut json: serde_json::Value =
            serde_json::from_str(&burn::config::config_to_json(&cfg)).expect("JSON");
        for (path, field, _) in CONFIG_ADDITIONS {
            let node = json
                .pointer_mut(&json_pointer(path))
                .expect("the path exists");
            assert!(
                node.as_object_mut()
                    .expect("an object")
                    .remove(field)
                    .is_some()
            );
        }
        let old = json.to_string();
        assert!(
            StsuConfig::load_binary(old.as_bytes()).is_err(),
            "burn alone refuses it"
        );
        let back = StsuConfig::read_stored(old.as_bytes()).expect("loads");
        assert_eq!(
            burn::config::config_to_json(&back),
            burn::config::config_to_json(&cfg)
        );
    }

    #[test]
    fn huge_networks_are_refused_before_they_are_built() {
        let wide = StsuConfig::tiny().with_transformer(
            TransformerConfig::new()
                .with_d_model(1_000_000)
                .with_n_heads(8),
        );
        let e = wide.validate().expect_err("d_model 10^6").to_string();
        assert!(
            e.starts_with("transformer.d_model is 1000000, at most 4096"),
            "{e}"
        );
        let many = StsuConfig::tiny().with_num_lane_queries(100_000);
        let e = many.validate().expect_err("10^5 queries").to_string();
        assert!(
            e.starts_with("num_lane_queries is 100000, at most 1000"),
            "{e}"
        );
        // Every field under its cap, the whole too big: the transformer's weight count.
        let deep = StsuConfig::tiny().with_transformer(
            TransformerConfig::new()
                .with_d_model(4096)
                .with_d_ff(16384)
                .with_num_encoder_layers(64)
                .with_num_decoder_layers(64),
        );
        let e = deep.validate().expect_err("3e10 weights").to_string();
        assert!(
            e.starts_with("the transformer would hold 3.006e10 weights"),
            "{e}"
        );
    }

    #[test]
    fn validation_names_the_setting() {
        let bad = StsuConfig::tiny().with_transformer(TransformerConfig::new().with_d_model(36));
        assert!(matches!(bad.validate(), Err(ConfigError::Invalid(m)) if m.contains("d_model")));
        let bad = StsuConfig::tiny().with_classes(vec!["car".into(), "car".into()]);
        assert!(matches!(bad.validate(), Err(ConfigError::Invalid(m)) if m.starts_with("classes")));
    }

    #[test]
    fn json_round_trip() {
        let cfg = StsuConfig::large();
        let json = burn::config::config_to_json(&cfg);
        let back = StsuConfig::load_binary(json.as_bytes()).expect("reads back");
        assert_eq!(burn::config::config_to_json(&back), json);
    }
}
