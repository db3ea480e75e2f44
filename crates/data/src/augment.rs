//! Forward-motion augmentation (the paper's supplementary material): the view of a camera
//! moved `beta` metres forward, synthesised from one image under a flat world, with the
//! labels moved to match.
//!
//! # The image
//!
//! A ground point at depth `z` in the moved view is at depth `z + beta` in the original
//! one. For an output pixel `(u, v)` below the horizon (`v > cy`) the flat world puts it at
//! `z = h · fy / (v - cy)`, `x = (u - cx) · z / fx` (`h` the camera height,
//! [`Pinhole::ground_point`]); the original camera saw that point at
//! `u' = cx + (u - cx) · z / (z + beta)`, `v' = cy + (v - cy) · z / (z + beta)`
//! ([`source_pixel`]). Pixels at or above the horizon keep their place (points at infinity
//! do not move), which makes the map continuous at the horizon. For `beta >= 0` every
//! source pixel lies inside the original image; the resampling is bilinear with the edge
//! pixels repeated ([`shift_image`]). Anything that is not flat ground (objects, buildings)
//! is stretched, as in the paper. Camera pitch and roll are ignored, as in the network's
//! flat-world positional encoding. Pixel centres are at integer coordinates (the
//! renderer's convention).
//!
//! # The labels
//!
//! [`shift_scene`]: every centerline and object moves by `-beta` in `z` and is clipped
//! again by the rules of [`crate::groundtruth`]: a lane keeps the part of its curve whose
//! grid cells lie in the ROI and the camera's horizontal field of view, is dropped with
//! fewer than [`MIN_VISIBLE_CELLS`] such cells, and is refitted with the same number of
//! control points; edges keep only surviving lanes; an object is kept when a footprint
//! corner lies in the ROI and the field of view. The visibility mask is not moved: the
//! shifted scene has none (training does not use it).

use std::collections::HashSet;

use geom::{BevBox, Bezier, Parametrisation, Pinhole, Point, Roi};
use image::{Rgb, RgbImage};
use scene::{Centerline, LaneGraph, Object, Scene};

use crate::groundtruth::{LANE_RESOLUTION, MIN_VISIBLE_CELLS};

/// Where the original camera saw what the camera moved `beta` metres forward sees at
/// `pixel` (`[u, v]`, pixels), under a flat world at `camera_height` below the camera.
///
/// Pixels at or above the horizon (and any input the flat world cannot place) map to
/// themselves.
pub fn source_pixel(camera: &Pinhole, camera_height: f64, beta: f64, pixel: Point) -> Point {
    let Some([_, z]) = camera.ground_point(pixel, camera_height) else {
        return pixel;
    };
    let s = z / (z + beta);
    if !(s.is_finite() && s > 0.0) {
        return pixel;
    }
    [
        camera.cx + (pixel[0] - camera.cx) * s,
        camera.cy + (pixel[1] - camera.cy) * s,
    ]
}

/// The image of the camera moved `beta` metres forward (see the module doc); `camera` is
/// the camera at `image`'s resolution.
pub fn shift_image(image: &RgbImage, camera: &Pinhole, camera_height: f64, beta: f64) -> RgbImage {
    let (w, h) = image.dimensions();
    let mut out = RgbImage::new(w, h);
    if w == 0 || h == 0 {
        return out;
    }
    for v in 0..h {
        for u in 0..w {
            let [su, sv] = source_pixel(camera, camera_height, beta, [f64::from(u), f64::from(v)]);
            out.put_pixel(u, v, bilinear(image, su, sv));
        }
    }
    out
}

/// Bilinear sample at `(x, y)` (pixel centres at integers), edge pixels repeated.
fn bilinear(image: &RgbImage, x: f64, y: f64) -> Rgb<u8> {
    let (w, h) = image.dimensions();
    let clamp = |t: f64, n: u32| t.clamp(0.0, f64::from(n - 1));
    let (x, y) = (clamp(x, w), clamp(y, h));
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let p = |xx: u32, yy: u32| image.get_pixel(xx, yy).0;
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    let mut out = [0u8; 3];
    for k in 0..3 {
        let top = f64::from(a[k]) * (1.0 - fx) + f64::from(b[k]) * fx;
        let bottom = f64::from(c[k]) * (1.0 - fx) + f64::from(d[k]) * fx;
        out[k] = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
    }
    Rgb(out)
}

/// The labels of the camera moved `beta` metres forward: `scene` moved by `-beta` in `z`
/// and clipped again to the ROI and `camera`'s field of view (see the module doc). Lanes
/// are refitted with their own number of control points and `fit`; scores and the order of
/// what survives are kept.
pub fn shift_scene(
    scene: &Scene,
    roi: &Roi,
    camera: &Pinhole,
    beta: f64,
    fit: Parametrisation,
) -> Scene {
    let mut kept: Vec<Option<usize>> = Vec::with_capacity(scene.lanes.lanes.len());
    let mut lanes = Vec::new();
    for lane in &scene.lanes.lanes {
        match shift_lane(lane, roi, camera, beta, fit) {
            Some(l) => {
                kept.push(Some(lanes.len()));
                lanes.push(l);
            }
            None => kept.push(None),
        }
    }
    let edges = scene
        .lanes
        .edges
        .iter()
        .filter_map(|&[i, j]| Some([(*kept.get(i)?)?, (*kept.get(j)?)?]))
        .collect();
    let n = kept.len();
    let association = scene.lanes.association.as_ref().and_then(|a| {
        let survivors: Vec<usize> = (0..n).filter(|&i| kept[i].is_some()).collect();
        (a.len() == n * n).then(|| {
            survivors
                .iter()
                .flat_map(|&i| survivors.iter().map(move |&j| a[i * n + j]))
                .collect()
        })
    });
    let objects = scene
        .objects
        .iter()
        .filter_map(|o| shift_object(o, roi, camera, beta))
        .collect();
    Scene {
        token: scene.token.clone(),
        lanes: LaneGraph {
            lanes,
            edges,
            association,
        },
        objects,
        visibility: None,
        semantic: None,
    }
}

/// One lane moved by `-beta` in z and clipped; `None` when too little of it stays visible.
fn shift_lane(
    lane: &Centerline,
    roi: &Roi,
    camera: &Pinhole,
    beta: f64,
    fit: Parametrisation,
) -> Option<Centerline> {
    let moved: Vec<Point> = lane.points.iter().map(|p| [p[0], p[1] - beta]).collect();
    let curve = Bezier::new(moved).ok()?;
    // Sample at most half the lane resolution apart (the curve length from a polyline).
    let coarse = curve.sample(64);
    let length: f64 = coarse.windows(2).map(|w| geom::distance(w[0], w[1])).sum();
    let n = ((length / (0.5 * LANE_RESOLUTION)).ceil() as usize + 1).clamp(2, 4000);
    let mut cells = HashSet::new();
    let mut visible = Vec::new();
    for p in curve.sample(n) {
        let Some((r, c)) = roi.cell_of(p) else {
            continue;
        };
        let [cx, cz] = roi.cell_center(r, c);
        if !camera.in_horizontal_fov(cx, cz) {
            continue;
        }
        cells.insert((r, c));
        visible.push(roi.to_normalised(p));
    }
    if cells.len() < MIN_VISIBLE_CELLS {
        return None;
    }
    let refit = Bezier::fit(&visible, lane.points.len(), fit)
        .ok()?
        .clipped(0.0, 1.0);
    Some(Centerline {
        points: refit.control().iter().map(|&q| roi.to_metres(q)).collect(),
        score: lane.score,
    })
}

/// One object moved by `-beta` in z; `None` when no footprint corner stays in the ROI and
/// the field of view.
fn shift_object(o: &Object, roi: &Roi, camera: &Pinhole, beta: f64) -> Option<Object> {
    let center = [o.center[0], o.center[1] - beta];
    let corners = BevBox::new(center, o.length, o.width, o.yaw).corners();
    let seen = corners
        .iter()
        .any(|&c| roi.contains(c) && camera.in_horizontal_fov(c[0], c[1]));
    seen.then(|| Object {
        center,
        ..o.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Pinhole {
        Pinhole {
            fx: 400.0,
            fy: 400.0,
            cx: 399.5,
            cy: 180.0,
            width: 800,
            height: 448,
        }
    }

    fn project_ground(cam: &Pinhole, h: f64, [x, z]: Point) -> Point {
        cam.project([x, h, z]).expect("in front")
    }

    /// A ground point seen in the original image lands where the moved camera sees it: the
    /// output pixel of its moved position samples the original pixel of the point.
    #[test]
    fn ground_points_land_on_the_resampled_pixel() {
        let (cam, h, beta) = (camera(), 1.6, 3.0);
        for ground in [[0.0, 10.0], [-4.0, 7.5], [6.0, 30.0], [1.2, 4.5]] {
            let original = project_ground(&cam, h, ground);
            let moved = project_ground(&cam, h, [ground[0], ground[1] - beta]);
            let src = source_pixel(&cam, h, beta, moved);
            assert!(
                geom::distance(src, original) < 1e-9,
                "{ground:?}: {src:?} vs {original:?}"
            );
        }
        // Above the horizon nothing moves; beta 0 is the identity.
        assert_eq!(source_pixel(&cam, h, beta, [10.0, 100.0]), [10.0, 100.0]);
        assert_eq!(source_pixel(&cam, h, 0.0, [10.0, 300.0]), [10.0, 300.0]);
    }

    /// The pixel value: a bright dot painted at a ground point of the original image shows
    /// at the moved position of that point in the shifted image.
    #[test]
    fn a_painted_ground_dot_moves_with_the_camera() {
        let (cam, h, beta) = (camera(), 1.6, 2.5);
        let ground = [1.0, 8.0];
        let mut img = RgbImage::from_pixel(800, 448, Rgb([10, 10, 10]));
        let [u, v] = project_ground(&cam, h, ground);
        let (ui, vi) = (u.round() as i64, v.round() as i64);
        for dv in -3..=3 {
            for du in -3..=3 {
                img.put_pixel((ui + du) as u32, (vi + dv) as u32, Rgb([250, 250, 250]));
            }
        }
        let out = shift_image(&img, &cam, h, beta);
        let [mu, mv] = project_ground(&cam, h, [ground[0], ground[1] - beta]);
        let px = out.get_pixel(mu.round() as u32, mv.round() as u32).0;
        assert!(px[0] > 200, "moved dot at ({mu:.1}, {mv:.1}) is {px:?}");
        // and the old place is dark again (the dot moved down and outwards)
        assert!((mv - v) > 5.0);
        assert!(out.get_pixel(ui as u32, (vi - 8) as u32).0[0] < 50);
    }

    fn lane(x: f64, z0: f64, z1: f64) -> Centerline {
        Centerline {
            points: vec![[x, z0], [x, 0.5 * (z0 + z1)], [x, z1]],
            score: None,
        }
    }

    #[test]
    fn labels_move_by_minus_beta_and_are_clipped() {
        let roi = Roi::default();
        let cam = camera();
        let beta = 4.0;
        let car = Object {
            class: "car".into(),
            center: [1.0, 20.0],
            length: 4.5,
            width: 1.9,
            yaw: 1.5,
            score: None,
        };
        let gone = Object {
            center: [0.0, 1.5],
            ..car.clone()
        };
        let scene = Scene {
            token: "t".into(),
            lanes: LaneGraph {
                // lane 0 is in view from z = 10 to 40; lane 1 ends near the camera and
                // vanishes once moved; lane 2 follows lane 0, lane 1 follows lane 2.
                lanes: vec![
                    lane(0.0, 10.0, 40.0),
                    lane(0.2, 2.0, 5.0),
                    lane(0.0, 40.0, 49.0),
                ],
                edges: vec![[0, 2], [2, 1]],
                association: None,
            },
            objects: vec![car.clone(), gone],
            visibility: Some("masks/t.png".into()),
            semantic: None,
        };
        let out = shift_scene(&scene, &roi, &cam, beta, Parametrisation::ChordLength);
        assert_eq!(out.lanes.lanes.len(), 2);
        assert_eq!(out.lanes.edges, vec![[0, 1]]);
        for (got, want) in out
            .lanes
            .lanes
            .iter()
            .zip([&scene.lanes.lanes[0], &scene.lanes.lanes[2]])
        {
            for (g, w) in got.points.iter().zip(&want.points) {
                assert!((g[0] - w[0]).abs() < 0.05, "{g:?} vs {w:?}");
                assert!((g[1] - (w[1] - beta)).abs() < 0.05, "{g:?} vs {w:?}");
            }
        }
        assert_eq!(out.objects.len(), 1);
        assert_eq!(out.objects[0].center, [1.0, 16.0]);
        assert_eq!(out.objects[0].yaw, car.yaw);
        assert_eq!(out.visibility, None);
    }

    /// A lane crossing the near edge after the move keeps only its visible part.
    #[test]
    fn a_lane_cut_by_the_near_edge_is_refitted_on_its_visible_part() {
        let roi = Roi::default();
        let scene = Scene {
            token: "t".into(),
            lanes: LaneGraph {
                lanes: vec![lane(0.0, 2.0, 20.0)],
                edges: vec![],
                association: None,
            },
            objects: vec![],
            visibility: None,
            semantic: None,
        };
        let out = shift_scene(&scene, &roi, &camera(), 5.0, Parametrisation::ChordLength);
        let p = &out.lanes.lanes[0].points;
        // The moved lane runs from z = -3 to 15; the FOV starts about 1 m ahead at x = 0.
        assert!(p[0][1] >= roi.z_min - 0.2 && p[0][1] < 2.5, "{p:?}");
        assert!((p[2][1] - 15.0).abs() < 0.2, "{p:?}");
    }
}
