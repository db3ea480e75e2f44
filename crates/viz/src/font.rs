//! A minimal 5 x 7 bitmap font for short captions ("GT", "pred", tokens, grid labels).
//!
//! Upper-case letters, digits, a little punctuation and `m` (for metres); other lower-case
//! letters are drawn as upper case and anything else as `?`. Glyphs are drawn as solid
//! squares of `scale` pixels, without anti-aliasing, so text stays crisp at small sizes.

use image::{Rgb as RgbPixel, RgbImage, Rgba, RgbaImage};

use crate::palette::Rgb;

/// Glyph width in font pixels.
pub const GLYPH_WIDTH: u32 = 5;
/// Glyph height in font pixels.
pub const GLYPH_HEIGHT: u32 = 7;
/// Horizontal advance per character in font pixels (the glyph and one pixel of space).
pub const ADVANCE: u32 = GLYPH_WIDTH + 1;

/// Rows of a glyph, top first; bit 4 is the leftmost pixel.
fn glyph(c: char) -> [u8; 7] {
    if c == 'm' {
        // The one lower-case letter: metres on grid labels.
        return [0x00, 0x00, 0x1A, 0x15, 0x15, 0x15, 0x15];
    }
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        ' ' => [0; 7],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        _ => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04],
    }
}

/// The size in pixels of `text` drawn at `scale`: `(width, height)`.
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    let n = text.chars().count() as u32;
    let w = if n == 0 { 0 } else { n * ADVANCE - 1 };
    (w * scale, GLYPH_HEIGHT * scale)
}

/// Calls `put(x, y)` for every lit pixel of `text` with its top-left corner at `(x, y)`.
fn rasterise(text: &str, x: i64, y: i64, scale: u32, mut put: impl FnMut(i64, i64)) {
    let s = i64::from(scale.max(1));
    for (k, c) in text.chars().enumerate() {
        let left = x + k as i64 * i64::from(ADVANCE) * s;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..GLYPH_WIDTH as i64 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        put(left + col * s + dx, y + row as i64 * s + dy);
                    }
                }
            }
        }
    }
}

/// Draws `text` onto an RGBA image (opaque pixels), top-left corner at `(x, y)`; pixels
/// outside the image are skipped.
pub fn draw_text(img: &mut RgbaImage, x: i64, y: i64, text: &str, scale: u32, colour: Rgb) {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    rasterise(text, x, y, scale, |px, py| {
        if (0..w).contains(&px) && (0..h).contains(&py) {
            img.put_pixel(
                px as u32,
                py as u32,
                Rgba([colour[0], colour[1], colour[2], 255]),
            );
        }
    });
}

/// Draws `text` onto an RGB image, top-left corner at `(x, y)`; pixels outside the image
/// are skipped.
pub fn draw_text_rgb(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: u32, colour: Rgb) {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    rasterise(text, x, y, scale, |px, py| {
        if (0..w).contains(&px) && (0..h).contains(&py) {
            img.put_pixel(px as u32, py as u32, RgbPixel(colour));
        }
    });
}

/// The text scale of a caption on a picture `width` pixels wide: 1 below 320 pixels, 2 up
/// to 960, then 3.
fn caption_scale(width: u32) -> u32 {
    match width {
        0..320 => 1,
        320..960 => 2,
        _ => 3,
    }
}

/// The box behind a caption: `(width, height, padding)`.
fn caption_box(text: &str, scale: u32) -> (u32, u32, u32) {
    let (tw, th) = text_size(text, scale);
    let pad = 2 * scale;
    (tw + 2 * pad, th + 2 * pad, pad)
}

/// Light caption text.
const CAPTION: Rgb = [235, 235, 235];

/// A caption in the top-left corner of an RGB image: light text on a darkened box, at a
/// scale that grows with the image (1 below 320 pixels of width, 2 up to 960, then 3).
pub fn caption(img: &mut RgbImage, text: &str) {
    let scale = caption_scale(img.width());
    let (bw, bh, pad) = caption_box(text, scale);
    for y in 0..bh.min(img.height()) {
        for x in 0..bw.min(img.width()) {
            // Darken to a quarter: the picture stays faintly visible behind the box.
            for c in &mut img.get_pixel_mut(x, y).0 {
                *c /= 4;
            }
        }
    }
    draw_text_rgb(img, i64::from(pad), i64::from(pad), text, scale, CAPTION);
}

/// [`caption`] on an RGBA image (alpha left as it is under the box).
pub fn caption_rgba(img: &mut RgbaImage, text: &str) {
    let scale = caption_scale(img.width());
    let (bw, bh, pad) = caption_box(text, scale);
    for y in 0..bh.min(img.height()) {
        for x in 0..bw.min(img.width()) {
            for c in &mut img.get_pixel_mut(x, y).0[..3] {
                *c /= 4;
            }
        }
    }
    draw_text(img, i64::from(pad), i64::from(pad), text, scale, CAPTION);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_pixels() {
        assert_eq!(text_size("GT", 1), (11, 7));
        assert_eq!(text_size("", 2), (0, 14));
        let mut img = RgbImage::new(20, 10);
        draw_text_rgb(&mut img, 0, 0, "T", 1, [255, 255, 255]);
        // The bar of the T is the whole first row, the stem the middle column.
        assert!((0..5).all(|x| img.get_pixel(x, 0).0 == [255, 255, 255]));
        assert_eq!(img.get_pixel(2, 6).0, [255, 255, 255]);
        assert_eq!(img.get_pixel(0, 6).0, [0, 0, 0]);
        // Off-image text is clipped, not a panic.
        draw_text_rgb(&mut img, -3, 8, "WW", 2, [1, 2, 3]);
        caption(&mut img, "pred");
        assert_eq!(img.get_pixel(2, 2).0, CAPTION);
        let mut rgba = RgbaImage::from_pixel(400, 40, Rgba([200, 200, 200, 255]));
        caption_rgba(&mut rgba, "GT");
        // Scale 2 at 400 pixels: the box is 2 * 11 + 8 = 30 wide; the G starts at (4, 4).
        assert_eq!(rgba.get_pixel(4 + 2, 4).0, [235, 235, 235, 255]);
        assert_eq!(rgba.get_pixel(29, 0).0, [50, 50, 50, 255]);
        assert_eq!(rgba.get_pixel(30, 0).0, [200, 200, 200, 255]);
    }

    #[test]
    fn every_glyph_is_five_wide() {
        for c in "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 -.,:/_()=+%#?".chars() {
            assert!(glyph(c).iter().all(|&row| row < 0x20), "{c}");
        }
    }
}
