//! Scenes drawn onto the camera image: BEV points lifted onto the ground plane and
//! projected with the pinhole camera.

use geom::{BevBox, Pinhole, Point};
use image::RgbImage;
use scene::Scene;

use crate::bev::{LaneColours, draw_dots};
use crate::canvas::{Canvas, MAX_SIDE};
use crate::palette;
use crate::select::{Selection, lane_alpha, select};

/// The ground plane in the camera frame (x right, y down, z forward), given by the camera's
/// height above it and the camera's pitch and roll relative to it (as a dataset records
/// them: pitch positive looking down, roll about the forward axis).
///
/// A BEV point `(x, z)` of a scene is the camera-frame `x` and `z` of a ground point
/// (docs/protocol.md §1: the BEV plane is the camera's x–z plane). [`Ground::camera_point`]
/// finds its `y`: the plane is
/// `sin(roll) cos(pitch) x + cos(roll) cos(pitch) y + sin(pitch) z = height`, so for a level
/// camera `y = height`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ground {
    /// Camera height above the ground (metres).
    pub height: f64,
    /// Pitch (radians, positive looks down).
    pub pitch: f64,
    /// Roll (radians).
    pub roll: f64,
}

impl Ground {
    /// The ground `height` metres below a level camera (no pitch, no roll).
    pub fn level(height: f64) -> Ground {
        Ground {
            height,
            pitch: 0.0,
            roll: 0.0,
        }
    }

    /// The camera-frame point `[x, y, z]` of the ground point whose BEV coordinates are
    /// `p = [x, z]`.
    pub fn camera_point(&self, p: Point) -> [f64; 3] {
        let [x, z] = p;
        if self.pitch == 0.0 && self.roll == 0.0 {
            return [x, self.height, z];
        }
        let (sp, cp) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        let y = (self.height - sr * cp * x - sp * z) / (cr * cp);
        [x, y, z]
    }
}

/// How a scene is drawn on the camera image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverlayStyle {
    /// What to show: thresholds, junction merging.
    pub selection: Selection,
    /// Lane colours (the default matches the BEV picture's).
    pub lane_colours: LaneColours,
    /// Line width in pixels; `None`: 1.5 pixels per 400 pixels of image width, at least 1.5.
    pub lane_width: Option<f32>,
    /// Draw the green start and red end dots.
    pub dots: bool,
    /// Draw the objects' footprints.
    pub objects: bool,
    /// Points closer than this (camera z, metres) are not drawn: lines are cut there.
    pub near: f64,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        OverlayStyle {
            selection: Selection::default(),
            lane_colours: LaneColours::PerLane,
            lane_width: None,
            dots: true,
            objects: true,
            near: 0.5,
        }
    }
}

/// Draws the lanes of `scene` onto the camera image: each BEV point `(x, z)` is taken at
/// ground level `y = camera_height` (camera frame: x right, y down, z forward, a level
/// camera) and projected with [`Pinhole::project`]; lines are clipped to the image.
///
/// For a camera with pitch or roll use [`project_scene_onto_image`] with its [`Ground`].
pub fn project_lanes_onto_image(
    img: &mut RgbImage,
    scene: &Scene,
    camera: &Pinhole,
    camera_height: f64,
) {
    let style = OverlayStyle {
        objects: false,
        ..OverlayStyle::default()
    };
    project_scene_onto_image(img, scene, camera, &Ground::level(camera_height), &style);
}

/// Draws `scene` onto the camera image: lanes (sampled at 50 points) as anti-aliased
/// lines with their start and end dots, and objects as the outlines of their footprints
/// with a heading mark, every point lifted onto `ground` and projected with `camera`.
///
/// When the image is not the camera's size, the camera is scaled to it
/// ([`Pinhole::scaled`]). Parts nearer than `style.near` are cut; lines are clipped to the
/// image. Images with a side above 16384 pixels are left unchanged.
pub fn project_scene_onto_image(
    img: &mut RgbImage,
    scene: &Scene,
    camera: &Pinhole,
    ground: &Ground,
    style: &OverlayStyle,
) {
    let cam = camera.resized_to(img.width(), img.height());
    let near = if style.near.is_finite() && style.near > 0.0 {
        style.near
    } else {
        1e-3
    };
    let project = |p: Point| -> Option<[f32; 2]> {
        // Near (or NaN) points are not drawn.
        let in_front = p[1] >= near;
        if !in_front {
            return None;
        }
        let q = cam.project(ground.camera_point(p))?;
        let finite = q[0].is_finite() && q[1].is_finite();
        finite.then_some([q[0] as f32, q[1] as f32])
    };
    let width = style
        .lane_width
        .unwrap_or((1.5 * img.width() as f32 / 400.0).max(1.5));
    if img.width() > MAX_SIDE || img.height() > MAX_SIDE {
        return; // larger than any canvas: left as it is
    }
    let selected = select(scene, &style.selection);
    let mut canvas = Canvas::from_rgb(img);
    if style.objects {
        for o in &selected.objects {
            let b = BevBox {
                center: o.center,
                length: o.length,
                width: o.width,
                yaw: o.yaw,
            };
            let corners: Option<Vec<[f32; 2]>> = b.corners().iter().map(|&c| project(c)).collect();
            let Some(corners) = corners else { continue };
            let colour = palette::class(&o.class);
            canvas.polygon(&corners, colour, 40, 230, width * 0.8);
            let [dx, dz] = b.direction();
            let front = [
                o.center[0] + dx * o.length / 2.0,
                o.center[1] + dz * o.length / 2.0,
            ];
            if let (Some(a), Some(f)) = (project(o.center), project(front)) {
                canvas.polyline(&[a, f], colour, 230, width * 0.8);
            }
        }
    }
    for lane in &selected.lanes {
        let colour = style.lane_colours.of(lane.index);
        let alpha = lane_alpha(lane.score);
        for run in near_runs(&lane.curve, near) {
            let pts: Vec<[f32; 2]> = run.iter().filter_map(|&p| project(p)).collect();
            canvas.polyline(&pts, colour, alpha, width);
        }
    }
    if style.dots {
        draw_dots(&mut canvas, &selected.lanes, width * 1.6, project);
    }
    *img = canvas.into_rgb();
}

/// The pieces of a BEV polyline with `z >= near`, cut exactly at `z = near` (a straight
/// segment on the ground projects to a straight segment in the image, so cutting in BEV is
/// exact).
fn near_runs(points: &[Point], near: f64) -> Vec<Vec<Point>> {
    let mut runs = Vec::new();
    let mut run: Vec<Point> = Vec::new();
    let cut = |a: Point, b: Point| {
        let t = (near - a[1]) / (b[1] - a[1]);
        [a[0] + t * (b[0] - a[0]), near]
    };
    for (k, &p) in points.iter().enumerate() {
        let inside = p[1] >= near;
        if k > 0 {
            let q = points[k - 1];
            let was_inside = q[1] >= near;
            if inside && !was_inside {
                run.push(cut(q, p));
            } else if !inside && was_inside {
                run.push(cut(q, p));
                runs.push(std::mem::take(&mut run));
            }
        }
        if inside {
            run.push(p);
        }
    }
    if run.len() >= 2 {
        runs.push(run);
    }
    runs.retain(|r| r.len() >= 2);
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_runs_cut_at_the_plane() {
        let pts = [[0.0, 2.0], [0.0, 0.0], [1.0, -1.0], [2.0, 1.0], [2.0, 3.0]];
        let runs = near_runs(&pts, 0.5);
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0], vec![[0.0, 2.0], [0.0, 0.5]]);
        assert_eq!(runs[1][0], [1.75, 0.5]);
        assert_eq!(runs[1].last(), Some(&[2.0, 3.0]));
        assert!(near_runs(&[[0.0, 0.1], [1.0, 0.2]], 0.5).is_empty());
    }

    #[test]
    fn level_ground_is_the_camera_height_below() {
        assert_eq!(
            Ground::level(1.6).camera_point([3.0, 20.0]),
            [3.0, 1.6, 20.0]
        );
        // Looking down, far ground points are higher in the camera frame.
        let g = Ground {
            height: 1.6,
            pitch: 0.05,
            roll: 0.0,
        };
        assert!(g.camera_point([0.0, 40.0])[1] < 1.6);
    }
}
