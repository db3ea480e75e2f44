//! [`StsuConfig`]: the whole network's configuration, its presets and its validation.

use std::fmt;

use burn::prelude::*;

use crate::backbone::{BackboneConfig, BlockKind, MobileNetV2Config, ResNetConfig};
use crate::head::{AsppConfig, DeepLabHeadConfig};
use crate::heads::{LaneHeadConfig, ObjectHeadConfig};
use crate::position::PositionEncodingConfig;
use crate::postprocess::PostProcessConfig;
use crate::transformer::TransformerConfig;

/// The names [`StsuConfig::preset`] knows.
pub const PRESETS: [&str; 3] = ["tiny", "small", "large"];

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
/// weights ship in a PyPI wheel (DESIGN.md); any other [`BackboneConfig`] can be set.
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

    /// The preset called `name` (one of [`PRESETS`]).
    ///
    /// # Errors
    /// [`ConfigError::UnknownPreset`] for any other name.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "small" => Ok(Self::small()),
            "large" => Ok(Self::large()),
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

    /// Checks every setting that [`StsuConfig::init`] would otherwise panic on.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first bad setting.
    pub fn validate(&self) -> Result<(), ConfigError> {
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
            "unknown model preset \"huge\" (known: tiny, small, large)"
        );
        assert_eq!(StsuConfig::large().transformer.num_encoder_layers, 4);
        assert_eq!(StsuConfig::small().transformer.num_decoder_layers, 3);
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
