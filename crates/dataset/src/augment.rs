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
//! again by the ground truth's own functions ([`crate::groundtruth`], docs/protocol.md §4),
//! as if the world had been labelled from the moved camera: a lane, cut into points at most
//! the lane resolution apart as a map lane is, keeps the points whose grid cells are in the
//! field-of-view mask, is dropped with fewer than [`MIN_VISIBLE_CELLS`] such cells and is
//! refitted from those points (with the ground truth's number of control points); edges keep
//! only surviving lanes; an object is kept when a footprint corner lies in the ROI and its
//! cell is in the mask. The visibility mask is not moved: the shifted scene has none
//! (training does not use it).

use geom::{BevBox, Bezier, Mask, Parametrisation, Pinhole, Point, Roi};
use image::{Rgb, RgbImage};
use scene::{Centerline, LaneGraph, Object, Scene};

use crate::groundtruth::{
    LANE_RESOLUTION, MIN_VISIBLE_CELLS, ViewGrid, discretise, fit_centerline, fov_mask,
    object_in_view,
};

/// Where the original camera saw what the camera moved `beta` metres forward sees at
/// `pixel` (`[u, v]`, pixels), under a flat world at `camera_height` below the camera.
///
/// Pixels at or above the horizon (and any input the flat world cannot place) map to
/// themselves.
pub(crate) fn source_pixel(camera: &Pinhole, camera_height: f64, beta: f64, pixel: Point) -> Point {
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
    let fov = fov_mask(roi, camera);
    let mut grid = ViewGrid::new(roi, &fov);
    let mut kept: Vec<Option<usize>> = Vec::with_capacity(scene.lanes.lanes.len());
    let mut lanes = Vec::new();
    for lane in &scene.lanes.lanes {
        match shift_lane(lane, roi, &mut grid, beta, fit) {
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
        .filter_map(|o| shift_object(o, roi, &fov, beta))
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

/// One lane moved by `-beta` in z, clipped by the ground truth's own rule (docs/protocol.md
/// §4.3: the cells of its points, at most [`LANE_RESOLUTION`] apart, in the field-of-view
/// mask; at least [`MIN_VISIBLE_CELLS`] of them); `None` when too little of it stays visible.
/// A lane the move does not clip keeps its curve (the ground truth of the moved world would
/// fit the same points); a clipped one is refitted from its visible points
/// ([`fit_centerline`]). The score is kept.
fn shift_lane(
    lane: &Centerline,
    roi: &Roi,
    grid: &mut ViewGrid<'_>,
    beta: f64,
    fit: Parametrisation,
) -> Option<Centerline> {
    let moved: Vec<Point> = lane.points.iter().map(|p| [p[0], p[1] - beta]).collect();
    let curve = Bezier::new(moved.clone()).ok()?;
    // The curve as the map's polyline would be: a fine polyline cut into steps of at most
    // the lane resolution, as the ground truth cuts a map lane.
    let points = discretise(&curve.sample(CURVE_SAMPLES), LANE_RESOLUTION);
    let mut visible = Vec::with_capacity(points.len());
    if grid.visible(points.iter().copied(), &mut visible) < MIN_VISIBLE_CELLS {
        return None;
    }
    let points = if visible.len() == points.len() {
        moved
    } else {
        fit_centerline(&visible, roi, fit)?.points
    };
    Some(Centerline {
        points,
        score: lane.score,
    })
}

/// Points of a moved curve before it is cut at the lane resolution: a quadratic over the
/// 50 m ROI is then within millimetres of its polyline.
const CURVE_SAMPLES: usize = 256;

/// One object moved by `-beta` in z; `None` when it leaves the view by the ground truth's
/// rule ([`object_in_view`]: a footprint corner in the ROI whose cell is in the field-of-view
/// mask).
fn shift_object(o: &Object, roi: &Roi, fov: &Mask, beta: f64) -> Option<Object> {
    let center = [o.center[0], o.center[1] - beta];
    let corners = BevBox::new(center, o.length, o.width, o.yaw).corners();
    object_in_view(roi, fov, &corners).then(|| Object {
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

    /// An augmented sample's labels are the ground truth's rules applied to the world seen
    /// from the moved camera. The labels know only the original ROI, so the world is first
    /// cut to it (objects outside the original labels removed, lane points beyond the far
    /// edge dropped): the moved camera's ROI reaches `beta` metres farther, where the
    /// augmentation has nothing to show. Level cameras: the augmentation's flat world ignores
    /// pitch and roll, so only for them is the move an exact shift of the BEV frame.
    #[test]
    fn shifted_labels_are_the_ground_truth_of_the_moved_camera() {
        use crate::groundtruth::ground_truth;
        use scene::ClassList;
        use synth::worldgen::{WorldConfig, generate_world, sample_rng};

        let (cfg, roi, classes) = (WorldConfig::default(), Roi::default(), ClassList::paper());
        let fit = Parametrisation::ChordLength;
        // A lane this long covers more than 10 cells whatever its direction.
        const SHORT: f64 = 4.0;
        let length = |l: &Centerline| -> f64 {
            l.points
                .windows(2)
                .map(|w| geom::distance(w[0], w[1]))
                .sum()
        };
        // The largest distance between corresponding points of two curves.
        let apart = |a: &Centerline, b: &Centerline| -> f64 {
            let curve = |l: &Centerline| Bezier::new(l.points.clone()).expect("a curve").sample(50);
            curve(a)
                .iter()
                .zip(&curve(b))
                .map(|(p, q)| geom::distance(*p, *q))
                .fold(0.0, f64::max)
        };
        let (mut objects, mut lanes, mut borderline, mut gaps) = (0, 0, 0, Vec::new());
        for seed in 0..40 {
            let (mut world, mut rig) = generate_world(&mut sample_rng(5, seed), &cfg);
            rig.pitch = 0.0;
            rig.roll = 0.0;
            let beta = 0.5 + 3.5 * (seed as f64 / 40.0);
            let original = ground_truth(&world, &rig, &roi, &classes, fit);
            // The world as far as the original labels go.
            world.objects.retain(|o| {
                let c = rig.ground_to_bev(o.center);
                original
                    .scene
                    .objects
                    .iter()
                    .any(|g| geom::distance(g.center, c) < 1e-6)
            });
            // (the grid's far edge: the last row of cells ends half a cell before z_max)
            for lane in &mut world.lanes {
                lane.centerline.retain(|&p| {
                    let z = rig.ground_to_bev(p)[1];
                    z < roi.z_min || roi.cell_of([0.0, z]).is_some()
                });
            }
            let (s, c) = rig.heading.sin_cos();
            rig.position = [rig.position[0] + beta * c, rig.position[1] + beta * s];
            let moved = ground_truth(&world, &rig, &roi, &classes, fit).scene;
            let shifted = shift_scene(&original.scene, &roi, &rig.intrinsics, beta, fit);

            // Objects: the same kept set, the same boxes.
            assert_eq!(shifted.objects.len(), moved.objects.len(), "seed {seed}");
            for (a, b) in shifted.objects.iter().zip(&moved.objects) {
                assert_eq!(a.class, b.class, "seed {seed}");
                assert!(
                    geom::distance(a.center, b.center) < 1e-6,
                    "seed {seed}: {a:?} {b:?}"
                );
                assert!((a.length - b.length).abs() < 1e-6 && (a.width - b.width).abs() < 1e-6);
            }
            objects += moved.objects.len();
            // Lanes: the same lanes and edges, the curves as close as the original fit is to
            // the map (the augmentation refits a clipped lane's fitted curve, not the map). Both
            // lists follow the world's lane order; a lane near the 10-cell limit may count
            // one cell more or less from the fitted curve, so a short lane may be in one
            // list only.
            let (a, b) = (&shifted.lanes.lanes, &moved.lanes.lanes);
            let (mut pairs, mut i, mut j) = (Vec::new(), 0, 0);
            while i < a.len() || j < b.len() {
                let gap = (i < a.len() && j < b.len()).then(|| apart(&a[i], &b[j]));
                if let Some(d) = gap.filter(|&d| d < 1.5) {
                    gaps.push(d);
                    pairs.push((i, j));
                    (i, j) = (i + 1, j + 1);
                } else if i < a.len() && length(&a[i]) < SHORT {
                    (i, borderline) = (i + 1, borderline + 1);
                } else if j < b.len() && length(&b[j]) < SHORT {
                    (j, borderline) = (j + 1, borderline + 1);
                } else {
                    panic!(
                        "seed {seed}: lane {i} of the shifted labels, {j} of the moved camera's: {:?} {:?} orig {:?}",
                        a.get(i),
                        b.get(j),
                        original.scene.lanes.lanes.get(i)
                    );
                }
            }
            let edges = |edges: &[[usize; 2]], side: fn(&(usize, usize)) -> usize| {
                let at = |k: usize| pairs.iter().position(|p| side(p) == k);
                let mut e: Vec<[usize; 2]> = edges
                    .iter()
                    .filter_map(|&[x, y]| Some([at(x)?, at(y)?]))
                    .collect();
                e.sort_unstable();
                e
            };
            assert_eq!(
                edges(&shifted.lanes.edges, |p| p.0),
                edges(&moved.lanes.edges, |p| p.1),
                "seed {seed}"
            );
            lanes += moved.lanes.lanes.len();
        }
        assert!(
            objects > 100 && lanes > 100,
            "{objects} objects, {lanes} lanes"
        );
        gaps.sort_by(f64::total_cmp);
        let (median, p95) = (gaps[gaps.len() / 2], gaps[gaps.len() * 95 / 100]);
        eprintln!(
            "{objects} objects, {lanes} lanes ({borderline} short ones in one list only); \
             curves apart by {median:.4} m (median), {p95:.3} m (95%), {:.3} m (most)",
            gaps[gaps.len() - 1]
        );
        assert!(
            borderline * 20 < lanes,
            "{borderline} of {lanes} lanes in one list only"
        );
        // A lane the move does not clip keeps its curve exactly; a clipped one differs by
        // the fit's error (measured: 1.3 cm median, 23 cm at the 95th percentile, 60 cm at
        // most), amplified where a lane runs along the edge of the view.
        assert!(median < 0.05 && p95 < 0.5, "median {median} m, 95% {p95} m");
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
