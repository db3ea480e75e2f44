//! The bird's-eye-view picture of a scene, drawn like the paper's figures: far at the top,
//! each centerline with a green start and a red end point.

use geom::{BevBox, Mask, Pinhole, Point, Roi};
use image::RgbaImage;
use scene::{Scene, SemanticMap};

use crate::canvas::{Canvas, MAX_SIDE};
use crate::font::{GLYPH_HEIGHT, draw_text};
use crate::palette::{self, Rgb};
use crate::select::{Selected, Selection, lane_alpha, select};

/// How lanes are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LaneColours {
    /// A distinct colour per lane ([`palette::lane`] of the lane's index in the scene), the
    /// same in the BEV and on the camera image.
    #[default]
    PerLane,
    /// One colour for every lane.
    Single(Rgb),
}

impl LaneColours {
    pub(crate) fn of(self, index: usize) -> Rgb {
        match self {
            LaneColours::PerLane => palette::lane(index),
            LaneColours::Single(c) => c,
        }
    }
}

/// How a BEV picture is drawn. [`BevStyle::default`] is a 400 x 400 picture (8 pixels per
/// metre, the ROI plus the metre between the camera and the ROI's near edge) of a ground
/// truth scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevStyle<'a> {
    /// Scale, pixels per metre (clamped to `[0.5, 64]`; 8 by default).
    pub px_per_metre: f64,
    /// The visibility mask (row 0 = far edge, as stored in a dataset), drawn as a lighter
    /// area. Cells follow [`Roi::cell_of`] when the mask has the ROI's grid size, and are
    /// stretched over the ROI otherwise.
    pub visibility: Option<&'a Mask>,
    /// The camera, for its horizontal field-of-view rays.
    pub camera: Option<Pinhole>,
    /// The refined semantic map (predictions), drawn as a translucent overlay: each cell
    /// tinted by the class colours ([`palette::class`]) weighted by the class
    /// probabilities ([`semantic_alpha`]: none up to [`SEMANTIC_FLOOR`], [`SEMANTIC_ALPHA`]
    /// at probability 1). Cells are mapped like the visibility mask.
    pub semantic: Option<&'a SemanticMap>,
    /// What to show: thresholds, edges, junction merging.
    pub selection: Selection,
    /// Lane colours.
    pub lane_colours: LaneColours,
    /// Centerline width in pixels.
    pub lane_width: f32,
    /// Radius of the end-point dot in pixels (the start dot is 0.55 of it, drawn on top,
    /// so a junction shows a green dot in a red ring).
    pub dot_radius: f32,
    /// Grid spacing in metres (`None`: no grid).
    pub grid_metres: Option<f64>,
    /// Label the grid's z lines with their distance.
    pub grid_labels: bool,
    /// Draw objects.
    pub objects: bool,
    /// Draw the ego camera (a triangle at the bottom centre) and, with `camera`, its rays.
    /// The picture then extends down to `z = 0` when the ROI starts in front of the camera.
    pub ego: bool,
}

impl Default for BevStyle<'_> {
    fn default() -> Self {
        BevStyle {
            px_per_metre: 8.0,
            visibility: None,
            camera: None,
            semantic: None,
            selection: Selection::default(),
            lane_colours: LaneColours::PerLane,
            lane_width: 2.5,
            dot_radius: 4.0,
            grid_metres: Some(10.0),
            grid_labels: true,
            objects: true,
            ego: true,
        }
    }
}

impl BevStyle<'_> {
    /// The style for predictions: [`Selection::predictions`] (score thresholds, merged
    /// junctions), otherwise the defaults.
    pub fn predictions() -> Self {
        BevStyle {
            selection: Selection::predictions(),
            ..BevStyle::default()
        }
    }
}

/// The mapping from metres to the pixels of a BEV picture: x to the right, z up (the far
/// edge `z_max` at the top row), the picture covering `[x_min, x_max] x [z_bottom, z_max]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevFrame {
    /// The region of interest.
    pub roi: Roi,
    /// Pixels per metre.
    pub px_per_metre: f64,
    /// The z at the bottom edge of the picture: `min(z_min, 0)` with the ego camera shown,
    /// `z_min` otherwise.
    pub z_bottom: f64,
}

impl BevFrame {
    /// The frame [`draw_bev`] uses for `roi` and `style`.
    pub fn new(roi: &Roi, style: &BevStyle<'_>) -> BevFrame {
        let px_per_metre = if style.px_per_metre.is_finite() {
            style.px_per_metre.clamp(0.5, 64.0)
        } else {
            8.0
        };
        let z_bottom = if style.ego {
            roi.z_min.min(0.0)
        } else {
            roi.z_min
        };
        BevFrame {
            roi: *roi,
            px_per_metre,
            z_bottom,
        }
    }

    /// Picture width in pixels.
    pub fn width(&self) -> u32 {
        side(self.roi.x_max - self.roi.x_min, self.px_per_metre)
    }

    /// Picture height in pixels.
    pub fn height(&self) -> u32 {
        side(self.roi.z_max - self.z_bottom, self.px_per_metre)
    }

    /// Continuous pixel coordinates `[col, row]` of the metric point `[x, z]`
    /// (pixel `(i, j)` covers `[i, i + 1) x [j, j + 1)`).
    pub fn to_pixel(&self, p: Point) -> Point {
        [
            (p[0] - self.roi.x_min) * self.px_per_metre,
            (self.roi.z_max - p[1]) * self.px_per_metre,
        ]
    }

    /// The metric point at continuous pixel coordinates `[col, row]`.
    pub fn to_metres(&self, px: Point) -> Point {
        [
            self.roi.x_min + px[0] / self.px_per_metre,
            self.roi.z_max - px[1] / self.px_per_metre,
        ]
    }

    fn px(&self, p: Point) -> [f32; 2] {
        let q = self.to_pixel(p);
        [q[0] as f32, q[1] as f32]
    }
}

fn side(metres: f64, scale: f64) -> u32 {
    let v = (metres * scale).round();
    if v.is_finite() && v >= 1.0 {
        v.min(f64::from(MAX_SIDE)) as u32
    } else {
        1
    }
}

/// The opacity of a semantic class at probability 1.
pub const SEMANTIC_ALPHA: f64 = 0.75;

/// Semantic probabilities at or below this are not drawn (the opacity rises linearly from 0
/// here to [`SEMANTIC_ALPHA`] at 1): an under-confident map's small probabilities would
/// otherwise tint the whole grid, outside the camera's view included.
pub const SEMANTIC_FLOOR: f64 = 0.1;

/// The overlay opacity of a class at probability `p` (see [`SEMANTIC_FLOOR`]).
pub fn semantic_alpha(p: f64) -> f64 {
    SEMANTIC_ALPHA * ((p - SEMANTIC_FLOOR) / (1.0 - SEMANTIC_FLOOR)).clamp(0.0, 1.0)
}

/// The cell `(row, col)` of a `rows x cols` raster over the ROI (row 0 the far edge) that
/// the metric point `p` falls in: [`Roi::cell_of`] when the raster has the ROI's grid size,
/// the raster stretched over the ROI otherwise.
fn raster_cell(rows: usize, cols: usize, roi: &Roi, p: Point) -> Option<(usize, usize)> {
    if rows == roi.rows() && cols == roi.cols() {
        return roi.cell_of(p);
    }
    if !roi.contains(p) || rows == 0 || cols == 0 {
        return None;
    }
    let q = roi.to_normalised(p);
    let r = ((q[1] * rows as f64) as usize).min(rows - 1);
    let c = ((q[0] * cols as f64) as usize).min(cols - 1);
    Some((r, c))
}

/// Whether the mask says the metric point `p` is visible.
fn visible(mask: &Mask, roi: &Roi, p: Point) -> bool {
    raster_cell(mask.rows(), mask.cols(), roi, p).is_some_and(|(r, c)| mask.get(r, c))
}

/// `base` tinted by the semantic map's classes at the metric point `p`.
fn tint(base: Rgb, map: &SemanticMap, roi: &Roi, p: Point) -> Rgb {
    let [rows, cols] = scene::semantic::GRID;
    let Some((r, c)) = raster_cell(rows, cols, roi, p) else {
        return base;
    };
    let mut out = base.map(f64::from);
    for (k, name) in map.classes().iter().enumerate() {
        let Some(plane) = map.plane(k) else { continue };
        let a = semantic_alpha(SemanticMap::probability(plane[r * cols + c]));
        if a > 0.0 {
            let colour = palette::class(name);
            for (o, &v) in out.iter_mut().zip(&colour) {
                *o = *o * (1.0 - a) + f64::from(v) * a;
            }
        }
    }
    out.map(|v| v.round().clamp(0.0, 255.0) as u8)
}

/// Draws `scene` seen from above over the region of interest `roi`.
///
/// The picture (see [`BevFrame`] for the pixel mapping) has a dark background, the
/// visibility mask as a lighter area, the refined semantic map (with
/// [`BevStyle::semantic`]) as a translucent class-coloured overlay, a faint grid, the ego camera as a triangle at the
/// bottom centre with its field-of-view rays, objects as class-coloured rotated boxes with
/// a heading mark (centre to the middle of the front edge, the `+yaw` side), and each
/// centerline sampled at 50 points from its Bezier control points as an anti-aliased
/// polyline with a green dot at its start and a red one at its end. Edges whose end and
/// start do not coincide are drawn as thin yellow connectors. A lane's score, when it has
/// one, sets its opacity.
pub fn draw_bev(scene: &Scene, roi: &Roi, opts: &BevStyle<'_>) -> RgbaImage {
    let frame = BevFrame::new(roi, opts);
    let mut canvas = Canvas::new(frame.width(), frame.height(), palette::BACKGROUND);
    canvas.shade(|i, j| {
        let p = frame.to_metres([f64::from(i) + 0.5, f64::from(j) + 0.5]);
        let base = if p[1] < roi.z_min {
            palette::BELOW_ROI
        } else if opts.visibility.is_some_and(|m| visible(m, roi, p)) {
            palette::VISIBLE
        } else {
            palette::BACKGROUND
        };
        Some(match opts.semantic {
            Some(map) => tint(base, map, roi, p),
            None => base,
        })
    });
    let labels = draw_grid(&mut canvas, &frame, opts);
    if opts.ego {
        draw_ego(&mut canvas, &frame, opts.camera.as_ref());
    }
    let selected = select(scene, &opts.selection);
    if opts.objects {
        draw_objects(&mut canvas, &frame, &selected);
    }
    draw_lanes(&mut canvas, &frame, &selected, opts);
    let mut img = canvas.into_rgba();
    if opts.grid_labels {
        for (text, x, y) in labels {
            draw_text(&mut img, x, y, &text, 1, palette::LABEL);
        }
    }
    img
}

/// Grid lines every `grid_metres` inside the ROI; returns the z labels to draw.
fn draw_grid(
    canvas: &mut Canvas,
    frame: &BevFrame,
    opts: &BevStyle<'_>,
) -> Vec<(String, i64, i64)> {
    let Some(step) = opts.grid_metres.filter(|s| s.is_finite() && *s > 0.0) else {
        return Vec::new();
    };
    let roi = &frame.roi;
    // Centred on pixel centres, so a 1-pixel line is crisp.
    let crisp = |v: f64| (v.floor() + 0.5) as f32;
    let (w, h) = (canvas.width() as f32, canvas.height() as f32);
    let top = frame.px([0.0, roi.z_max])[1];
    let bottom = frame.px([0.0, roi.z_min])[1];
    let mut labels = Vec::new();
    let mut x = (roi.x_min / step).ceil() * step;
    while x <= roi.x_max {
        let c = crisp(frame.to_pixel([x, 0.0])[0]).min(w - 0.5);
        canvas.polyline(
            &[[c, top], [c, bottom]],
            palette::GRID,
            palette::GRID_ALPHA,
            1.0,
        );
        x += step;
    }
    let mut z = (roi.z_min / step).ceil() * step;
    while z <= roi.z_max {
        let r = crisp(frame.to_pixel([0.0, z])[1]).clamp(0.5, h - 0.5);
        canvas.polyline(&[[0.0, r], [w, r]], palette::GRID, palette::GRID_ALPHA, 1.0);
        if z < roi.z_max {
            let label = format!("{}m", z.round());
            labels.push((label, 3, r as i64 - GLYPH_HEIGHT as i64 - 1));
        }
        z += step;
    }
    labels
}

/// The ego camera at `(0, 0)` as a small triangle pointing forward, and its FOV rays.
fn draw_ego(canvas: &mut Canvas, frame: &BevFrame, camera: Option<&Pinhole>) {
    let [cx, cy] = frame.px([0.0, 0.0]);
    if let Some(cam) = camera.filter(|c| c.fx > 0.0 && c.fx.is_finite()) {
        // The rays through the image's left and right edges: x / z = (u - cx) / fx.
        let far = frame.roi.z_max;
        for u in [0.0, f64::from(cam.width)] {
            let slope = (u - cam.cx) / cam.fx;
            let end = frame.px([slope * far, far]);
            canvas.polyline(&[[cx, cy], end], palette::EGO, 90, 1.0);
        }
    }
    let s = (frame.px_per_metre as f32 * 1.1).clamp(4.0, 16.0);
    canvas.polygon(
        &[
            [cx, cy - s],
            [cx - 0.6 * s, cy - 0.05],
            [cx + 0.6 * s, cy - 0.05],
        ],
        palette::EGO,
        230,
        0,
        0.0,
    );
}

fn draw_objects(canvas: &mut Canvas, frame: &BevFrame, selected: &Selected<'_>) {
    for o in &selected.objects {
        let colour = palette::class(&o.class);
        // The box as stored (no swapping of length and width).
        let b = BevBox {
            center: o.center,
            length: o.length,
            width: o.width,
            yaw: o.yaw,
        };
        let corners = b.corners().map(|c| frame.px(c));
        canvas.polygon(&corners, colour, 70, 255, 2.0);
        let [dx, dz] = b.direction();
        let front = [
            o.center[0] + dx * o.length / 2.0,
            o.center[1] + dz * o.length / 2.0,
        ];
        canvas.polyline(&[frame.px(o.center), frame.px(front)], colour, 255, 2.0);
    }
}

fn draw_lanes(canvas: &mut Canvas, frame: &BevFrame, selected: &Selected<'_>, opts: &BevStyle<'_>) {
    let lanes = &selected.lanes;
    // Connectors where an edge's end and start are apart (predictions, unmerged).
    for &[a, b] in &selected.edges {
        let (Some(end), Some(start)) = (lanes[a].control.last(), lanes[b].control.first()) else {
            continue;
        };
        let apart = (end[0] - start[0]).hypot(end[1] - start[1]) > 0.25;
        if apart {
            canvas.polyline(&[frame.px(*end), frame.px(*start)], palette::EDGE, 200, 1.0);
        }
    }
    for lane in lanes {
        let pts: Vec<[f32; 2]> = lane.curve.iter().map(|&p| frame.px(p)).collect();
        canvas.polyline(
            &pts,
            opts.lane_colours.of(lane.index),
            lane_alpha(lane.score),
            opts.lane_width,
        );
    }
    draw_dots(canvas, lanes, opts.dot_radius, |p| Some(frame.px(p)));
}

/// Red end dots, then green start dots (smaller, on top): a junction shows both.
pub(crate) fn draw_dots(
    canvas: &mut Canvas,
    lanes: &[crate::select::Lane],
    radius: f32,
    px: impl Fn(Point) -> Option<[f32; 2]>,
) {
    for lane in lanes {
        if let Some(end) = lane.control.last().and_then(|&p| px(p)) {
            canvas.disc(end, radius, palette::END, lane_alpha(lane.score));
        }
    }
    for lane in lanes {
        if let Some(start) = lane.control.first().and_then(|&p| px(p)) {
            canvas.disc(start, radius * 0.55, palette::START, lane_alpha(lane.score));
        }
    }
}
