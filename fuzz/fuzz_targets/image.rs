//! The image path of `predict` and `train`: an image file decoded by `image` (format from
//! the content, the crate's default memory limits), converted to RGB and resized to the
//! network's input with the filter both use; then the visibility-mask reader
//! (`data::dataset::decode_mask_png`) on the same bytes.
#![no_main]

use image::imageops::FilterType;
use libfuzzer_sys::fuzz_target;

/// The `tiny` preset's input size (width, height).
const INPUT: (u32, u32) = (112, 64);

fuzz_target!(|data: &[u8]| {
    let reader = match image::ImageReader::new(std::io::Cursor::new(data)).with_guessed_format() {
        Ok(r) => r,
        Err(_) => return,
    };
    if let Ok(img) = reader.decode() {
        let rgb = img.to_rgb8();
        let resized = image::imageops::resize(&rgb, INPUT.0, INPUT.1, FilterType::Triangle);
        assert_eq!(resized.dimensions(), INPUT);
    }
    let _ = std::hint::black_box(data::dataset::decode_mask_png(data, 20, 10));
});
