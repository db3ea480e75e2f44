//! The paper's presets build; their sizes; a forward at a reduced input size.

use burn::module::Module;
use burn::prelude::*;
use model::{StsuConfig, num_trainable_params};

#[test]
fn small_and_large_build_and_count_parameters() {
    let dev = Device::flex();
    dev.seed(31);
    let mut counts = Vec::new();
    for name in ["small", "large"] {
        let cfg = StsuConfig::preset(name).expect("preset");
        let net = cfg.init(&dev);
        let (trainable, all) = (num_trainable_params(&net), net.num_params());
        println!("{name}: {trainable} trainable parameters ({all} with batch-norm statistics)");
        counts.push(trainable);
        // A reduced input (64 x 112 -> 4 x 7 tokens) keeps the test fast.
        let mut small_input = cfg.clone();
        small_input.input_size = [64, 112];
        let out = net.forward(crate::common::input(&small_input, &[false], &dev, 32));
        assert_eq!(out.lanes.logits.dims(), [1, 100, 2]);
        assert_eq!(out.lanes.assoc_logits.dims(), [1, 100, 100]);
        assert_eq!(out.objects.logits.dims(), [1, 100, 7]);
        assert_eq!(out.aux.len(), cfg.transformer.num_decoder_layers - 1);
    }
    // large = small + 2 encoder layers + 1 decoder layer.
    let d = 256;
    let mha = 4 * (d * d + d);
    let ffn = d * 512 + 512 + 512 * d + d;
    let encoder_layer = mha + ffn + 2 * 2 * d;
    let decoder_layer = 2 * mha + ffn + 3 * 2 * d;
    assert_eq!(counts[1] - counts[0], 2 * encoder_layer + decoder_layer);
}
