//! A thin layer over tiny-skia: a canvas with the few primitives the pictures use, and
//! conversions to and from `image` buffers.

use image::{RgbImage, RgbaImage};
use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, Stroke, Transform,
};

use crate::palette::Rgb;

/// An anti-aliased drawing surface in pixel coordinates (x right, y down; pixel `(i, j)`
/// covers `[i, i + 1) x [j, j + 1)`).
pub(crate) struct Canvas {
    pixmap: Pixmap,
}

fn paint(colour: Rgb, alpha: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(colour[0], colour[1], colour[2], alpha));
    p.anti_alias = true;
    p
}

impl Canvas {
    /// A canvas filled with an opaque colour. Sizes are clamped to `1..=MAX_SIDE`.
    pub fn new(width: u32, height: u32, background: Rgb) -> Canvas {
        let (width, height) = (width.clamp(1, MAX_SIDE), height.clamp(1, MAX_SIDE));
        let mut pixmap =
            Pixmap::new(width, height).unwrap_or_else(|| unreachable_pixmap(width, height));
        pixmap.fill(Color::from_rgba8(
            background[0],
            background[1],
            background[2],
            255,
        ));
        Canvas { pixmap }
    }

    /// A canvas holding an (opaque) RGB image.
    pub fn from_rgb(img: &RgbImage) -> Canvas {
        let mut canvas = Canvas::new(img.width(), img.height(), [0, 0, 0]);
        for (dst, src) in canvas
            .pixmap
            .data_mut()
            .chunks_exact_mut(4)
            .zip(img.as_raw().chunks_exact(3))
        {
            dst[..3].copy_from_slice(src);
            dst[3] = 255;
        }
        canvas
    }

    pub fn width(&self) -> u32 {
        self.pixmap.width()
    }

    pub fn height(&self) -> u32 {
        self.pixmap.height()
    }

    /// Sets pixels directly from a function of the pixel centre; `None` keeps the pixel.
    pub fn shade(&mut self, mut f: impl FnMut(u32, u32) -> Option<Rgb>) {
        let w = self.pixmap.width();
        for (k, px) in self.pixmap.data_mut().chunks_exact_mut(4).enumerate() {
            let (x, y) = (k as u32 % w, k as u32 / w);
            if let Some(c) = f(x, y) {
                px.copy_from_slice(&[c[0], c[1], c[2], 255]);
            }
        }
    }

    /// A polyline of `width` pixels with round caps and joins.
    pub fn polyline(&mut self, points: &[[f32; 2]], colour: Rgb, alpha: u8, width: f32) {
        let mut pb = PathBuilder::new();
        let mut started = false;
        for p in points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
        {
            if started {
                pb.line_to(p[0], p[1]);
            } else {
                pb.move_to(p[0], p[1]);
                started = true;
            }
        }
        let Some(path) = pb.finish() else { return };
        let stroke = Stroke {
            width,
            line_cap: LineCap::Round,
            line_join: LineJoin::Round,
            ..Stroke::default()
        };
        self.pixmap.stroke_path(
            &path,
            &paint(colour, alpha),
            &stroke,
            Transform::identity(),
            None,
        );
    }

    /// A closed polygon, filled (`fill_alpha > 0`) and outlined (`width > 0`).
    pub fn polygon(
        &mut self,
        points: &[[f32; 2]],
        colour: Rgb,
        fill_alpha: u8,
        line_alpha: u8,
        width: f32,
    ) {
        if points
            .iter()
            .any(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return;
        }
        let mut pb = PathBuilder::new();
        for (k, p) in points.iter().enumerate() {
            if k == 0 {
                pb.move_to(p[0], p[1]);
            } else {
                pb.line_to(p[0], p[1]);
            }
        }
        pb.close();
        let Some(path) = pb.finish() else { return };
        if fill_alpha > 0 {
            self.pixmap.fill_path(
                &path,
                &paint(colour, fill_alpha),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
        if width > 0.0 && line_alpha > 0 {
            let stroke = Stroke {
                width,
                line_join: LineJoin::Miter,
                ..Stroke::default()
            };
            self.pixmap.stroke_path(
                &path,
                &paint(colour, line_alpha),
                &stroke,
                Transform::identity(),
                None,
            );
        }
    }

    /// A filled disc.
    pub fn disc(&mut self, centre: [f32; 2], radius: f32, colour: Rgb, alpha: u8) {
        if !(centre[0].is_finite() && centre[1].is_finite() && radius > 0.0) {
            return;
        }
        if let Some(path) = PathBuilder::from_circle(centre[0], centre[1], radius) {
            self.pixmap.fill_path(
                &path,
                &paint(colour, alpha),
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }

    /// The picture as straight-alpha RGBA.
    pub fn into_rgba(self) -> RgbaImage {
        let (w, h) = (self.pixmap.width(), self.pixmap.height());
        let mut data = Vec::with_capacity(w as usize * h as usize * 4);
        for p in self.pixmap.pixels() {
            let c = p.demultiply();
            data.extend_from_slice(&[c.red(), c.green(), c.blue(), c.alpha()]);
        }
        RgbaImage::from_raw(w, h, data).unwrap_or_else(|| RgbaImage::new(w, h))
    }

    /// The picture as RGB (the canvas is opaque: alpha dropped).
    pub fn into_rgb(self) -> RgbImage {
        let (w, h) = (self.pixmap.width(), self.pixmap.height());
        let mut data = Vec::with_capacity(w as usize * h as usize * 3);
        for p in self.pixmap.pixels() {
            let c = p.demultiply();
            data.extend_from_slice(&[c.red(), c.green(), c.blue()]);
        }
        RgbImage::from_raw(w, h, data).unwrap_or_else(|| RgbImage::new(w, h))
    }
}

/// The largest side of a canvas, in pixels.
pub(crate) const MAX_SIDE: u32 = 16384;

/// tiny-skia refuses only zero sizes and sizes whose byte count overflows `i32`; both are
/// excluded by the clamp in [`Canvas::new`].
fn unreachable_pixmap(width: u32, height: u32) -> Pixmap {
    panic!("cannot allocate a {width} x {height} picture")
}
