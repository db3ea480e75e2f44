//! Composing pictures: panels side by side, and grids of thumbnails.

use image::imageops::{self, FilterType};
use image::{Rgb as RgbPixel, RgbImage, RgbaImage};

use crate::palette;

/// Pixels between two panels.
pub const GAP: u32 = 4;

/// `img` resized to `height` rows, its aspect kept (a copy when it already has that height).
fn to_height(img: &RgbImage, height: u32) -> RgbImage {
    if img.height() == height || img.height() == 0 {
        return img.clone();
    }
    let w = (f64::from(img.width()) * f64::from(height) / f64::from(img.height()))
        .round()
        .max(1.0) as u32;
    imageops::resize(img, w, height, FilterType::Triangle)
}

/// An RGBA picture composited over the panel background.
fn flatten(img: &RgbaImage) -> RgbImage {
    let bg = palette::PANEL_BACKGROUND;
    RgbImage::from_fn(img.width(), img.height(), |x, y| {
        let [r, g, b, a] = img.get_pixel(x, y).0;
        let mix = |c: u8, d: u8| {
            ((u16::from(c) * u16::from(a) + u16::from(d) * (255 - u16::from(a)) + 127) / 255) as u8
        };
        RgbPixel([mix(r, bg[0]), mix(g, bg[1]), mix(b, bg[2])])
    })
}

/// The camera image and the BEV panels in a row, every picture scaled (aspect kept) to the
/// tallest one's height, [`GAP`] pixels apart on a dark background.
///
/// The result is `H` high and `sum(w_i * H / h_i) + GAP * panels.len()` wide (each scaled
/// width rounded).
pub fn side_by_side(camera_image: &RgbImage, panels: &[RgbaImage]) -> RgbImage {
    let mut parts = vec![camera_image.clone()];
    parts.extend(panels.iter().map(flatten));
    row(&parts)
}

/// Pictures in a row, each scaled to the tallest one's height, [`GAP`] pixels apart.
pub fn row(parts: &[RgbImage]) -> RgbImage {
    let height = parts.iter().map(RgbImage::height).max().unwrap_or(0).max(1);
    let scaled: Vec<RgbImage> = parts.iter().map(|p| to_height(p, height)).collect();
    let gaps = GAP * (scaled.len().saturating_sub(1)) as u32;
    let width = scaled.iter().map(RgbImage::width).sum::<u32>() + gaps;
    let mut out = RgbImage::from_pixel(width.max(1), height, RgbPixel(palette::PANEL_BACKGROUND));
    let mut x = 0i64;
    for p in &scaled {
        imageops::replace(&mut out, p, x, 0);
        x += i64::from(p.width() + GAP);
    }
    out
}

/// Thumbnails of `images` in a grid of `columns` columns (rows as needed), each scaled to
/// `cell_width` pixels wide (aspect kept) and placed top-left in cells as tall as the
/// tallest thumbnail, [`GAP`] / 2 pixels apart.
pub fn grid(images: &[RgbImage], columns: usize, cell_width: u32) -> RgbImage {
    let columns = columns.max(1);
    let cell_width = cell_width.max(1);
    let thumbs: Vec<RgbImage> = images
        .iter()
        .map(|img| {
            if img.width() == 0 || img.height() == 0 {
                return RgbImage::new(1, 1);
            }
            let h = (f64::from(img.height()) * f64::from(cell_width) / f64::from(img.width()))
                .round()
                .max(1.0) as u32;
            imageops::resize(img, cell_width, h, FilterType::Triangle)
        })
        .collect();
    let cell_height = thumbs.iter().map(RgbImage::height).max().unwrap_or(1);
    let rows = thumbs.len().div_ceil(columns).max(1);
    let cols = columns.min(thumbs.len()).max(1);
    let gap = GAP / 2;
    let width = cols as u32 * cell_width + (cols as u32 - 1) * gap;
    let height = rows as u32 * cell_height + (rows as u32 - 1) * gap;
    let mut out = RgbImage::from_pixel(width, height, RgbPixel(palette::PANEL_BACKGROUND));
    for (k, t) in thumbs.iter().enumerate() {
        let (r, c) = ((k / columns) as u32, (k % columns) as u32);
        let x = c * (cell_width + gap);
        let y = r * (cell_height + gap);
        imageops::replace(&mut out, t, i64::from(x), i64::from(y));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgba;

    #[test]
    fn side_by_side_sizes() {
        let cam = RgbImage::new(200, 112);
        let bev = RgbaImage::from_pixel(400, 400, Rgba([255, 0, 0, 255]));
        let out = side_by_side(&cam, &[bev.clone(), bev]);
        // The camera image is scaled to 400 rows: 200 * 400 / 112 = 714.3 -> 714.
        assert_eq!(out.dimensions(), (714 + 400 + 400 + 2 * GAP, 400));
        assert_eq!(out.get_pixel(714 + GAP + 10, 10).0, [255, 0, 0]);
        assert_eq!(out.get_pixel(714 + 1, 10).0, palette::PANEL_BACKGROUND);
        let alone = side_by_side(&cam, &[]);
        assert_eq!(alone.dimensions(), (200, 112));
    }

    #[test]
    fn transparent_panels_show_the_background() {
        let cam = RgbImage::new(10, 10);
        let clear = RgbaImage::new(10, 10);
        let out = side_by_side(&cam, &[clear]);
        assert_eq!(out.get_pixel(10 + GAP, 0).0, palette::PANEL_BACKGROUND);
    }

    #[test]
    fn grid_sizes() {
        let imgs = vec![RgbImage::new(100, 50); 5];
        let g = grid(&imgs, 4, 40);
        assert_eq!(g.dimensions(), (4 * 40 + 3 * (GAP / 2), 2 * 20 + GAP / 2));
        let one = grid(&imgs[..1], 4, 40);
        assert_eq!(one.dimensions(), (40, 20));
    }
}
