//! The image path of `prepare`, `train` and `predict`: the bytes of a camera image decoded
//! by `dataset::decode_image` (JPEG or PNG by content, `image`'s default memory
//! limits, cut JPEGs refused), then resized to the network's input with the filter both use;
//! and the visibility-mask reader (`dataset::decode_mask_png`) on the same bytes.
#![no_main]

use image::imageops::FilterType;
use libfuzzer_sys::fuzz_target;

/// The `tiny` preset's input size (width, height).
const INPUT: (u32, u32) = (112, 64);

fuzz_target!(|data: &[u8]| {
    if let Ok(rgb) = dataset::decode_image(data) {
        let resized = image::imageops::resize(&rgb, INPUT.0, INPUT.1, FilterType::Triangle);
        assert_eq!(resized.dimensions(), INPUT);
    }
    let _ = std::hint::black_box(dataset::decode_mask_png(data, 20, 10));
});
