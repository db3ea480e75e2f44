//! Pixel-level tests of the pictures: where the dots, boxes and projected lanes land.

use geom::{Mask, Pinhole, Roi};
use image::{Rgb as RgbPixel, RgbImage, RgbaImage};
use scene::{Centerline, Object, Scene};

use crate::palette;
use crate::*;

fn lane(points: &[[f64; 2]], score: Option<f64>) -> Centerline {
    Centerline {
        points: points.to_vec(),
        score,
    }
}

fn rgb(img: &RgbaImage, p: [f64; 2]) -> [u8; 3] {
    let px = img.get_pixel(p[0] as u32, p[1] as u32).0;
    [px[0], px[1], px[2]]
}

fn camera() -> Pinhole {
    Pinhole {
        fx: 640.0,
        fy: 640.0,
        cx: 400.0,
        cy: 224.0,
        width: 800,
        height: 448,
    }
}

#[test]
fn start_is_green_and_end_is_red_at_the_scaled_positions() {
    let roi = Roi::default();
    let mut s = Scene::new("t");
    s.lanes
        .lanes
        .push(lane(&[[-10.0, 5.0], [-8.0, 20.0], [-6.0, 35.0]], None));
    for scale in [4.0, 8.0, 10.0] {
        let style = BevStyle {
            px_per_metre: scale,
            ..BevStyle::default()
        };
        let img = draw_bev(&s, &roi, &style);
        // 50 m wide; 50 m high with the metre below the ROI down to the camera.
        assert_eq!(
            img.dimensions(),
            ((50.0 * scale) as u32, (50.0 * scale) as u32)
        );
        // x = -10 is 15 m from the left edge, z = 5 is 45 m below the far edge.
        let start = [15.0 * scale, 45.0 * scale];
        let end = [19.0 * scale, 15.0 * scale];
        assert_eq!(BevFrame::new(&roi, &style).to_pixel([-10.0, 5.0]), start);
        assert_eq!(rgb(&img, start), palette::START, "scale {scale}");
        assert_eq!(rgb(&img, end), palette::END, "scale {scale}");
        // The middle of the curve (t = 0.5 is the middle control point of a straight
        // quadratic) has the lane's colour.
        let mid = [17.0 * scale, 30.0 * scale];
        assert_eq!(rgb(&img, mid), palette::lane(0), "scale {scale}");
    }
}

#[test]
fn without_ego_the_picture_is_the_roi() {
    let style = BevStyle {
        ego: false,
        ..BevStyle::default()
    };
    let img = draw_bev(&Scene::new("t"), &Roi::default(), &style);
    assert_eq!(img.dimensions(), (400, 392));
}

#[test]
fn object_box_covers_its_pixels() {
    let roi = Roi::default();
    let style = BevStyle {
        grid_metres: None,
        ego: false,
        ..BevStyle::default()
    };
    let frame = BevFrame::new(&roi, &style);
    let mut s = Scene::new("t");
    // A car 20 m ahead, 4 m right, its long side along x (yaw 0): x in [2, 6], z in [19, 21].
    s.objects.push(Object {
        class: "car".into(),
        center: [4.0, 20.0],
        length: 4.0,
        width: 2.0,
        yaw: 0.0,
        score: None,
    });
    let img = draw_bev(&s, &roi, &style);
    let car = palette::class("car");
    // Inside, off the heading mark: tinted towards the car colour over the background.
    let inside = rgb(&img, frame.to_pixel([3.0, 20.6]));
    assert_ne!(inside, palette::BACKGROUND);
    assert!(inside[2] > palette::BACKGROUND[2] + 40, "{inside:?}");
    // The outline and the heading mark (centre to the front edge at x = 6) in full colour.
    assert_eq!(rgb(&img, frame.to_pixel([4.0, 21.0])), car);
    assert_eq!(rgb(&img, frame.to_pixel([5.0, 20.0])), car);
    // Outside the box: background.
    assert_eq!(rgb(&img, frame.to_pixel([8.0, 20.0])), palette::BACKGROUND);
    assert_eq!(rgb(&img, frame.to_pixel([4.0, 23.0])), palette::BACKGROUND);
    // Turned by 90 degrees the box covers z in [18, 22] instead.
    s.objects[0].yaw = std::f64::consts::FRAC_PI_2;
    let img = draw_bev(&s, &roi, &style);
    assert_eq!(rgb(&img, frame.to_pixel([6.0, 20.0])), palette::BACKGROUND);
    assert_ne!(rgb(&img, frame.to_pixel([4.4, 21.5])), palette::BACKGROUND);
}

#[test]
fn visibility_mask_is_lighter() {
    let roi = Roi::default();
    let mut mask = Mask::new(roi.rows(), roi.cols());
    // The cell holding (0, 25.5) and its neighbours.
    let (r, c) = roi.cell_of([0.0, 25.5]).expect("inside");
    for dr in 0..3 {
        for dc in 0..3 {
            mask.set(r + dr - 1, c + dc - 1, true);
        }
    }
    let style = BevStyle {
        visibility: Some(&mask),
        grid_metres: None,
        ..BevStyle::default()
    };
    let frame = BevFrame::new(&roi, &style);
    let img = draw_bev(&Scene::new("t"), &roi, &style);
    assert_eq!(rgb(&img, frame.to_pixel([0.0, 25.5])), palette::VISIBLE);
    assert_eq!(rgb(&img, frame.to_pixel([2.0, 25.5])), palette::BACKGROUND);
    // Below the ROI's near edge (z < 1): the darker strip.
    assert_eq!(rgb(&img, frame.to_pixel([10.0, 0.5])), palette::BELOW_ROI);
}

#[test]
fn scores_fade_predicted_lanes_and_thresholds_hide_them() {
    let roi = Roi::default();
    let mut s = Scene::new("p");
    s.lanes
        .lanes
        .push(lane(&[[-5.0, 5.0], [-5.0, 40.0]], Some(0.95)));
    s.lanes
        .lanes
        .push(lane(&[[5.0, 5.0], [5.0, 40.0]], Some(0.35)));
    s.lanes
        .lanes
        .push(lane(&[[10.0, 5.0], [10.0, 40.0]], Some(0.2)));
    let style = BevStyle {
        lane_colours: LaneColours::Single([255, 255, 255]),
        grid_metres: None,
        ..BevStyle::predictions()
    };
    let frame = BevFrame::new(&roi, &style);
    let img = draw_bev(&s, &roi, &style);
    let strong = rgb(&img, frame.to_pixel([-5.0, 20.0]));
    let weak = rgb(&img, frame.to_pixel([5.0, 20.0]));
    assert!(strong[0] > weak[0] && weak[0] > palette::BACKGROUND[0] + 50);
    // Score 0.2 is below the 0.3 threshold: not drawn.
    assert_eq!(rgb(&img, frame.to_pixel([10.0, 20.0])), palette::BACKGROUND);
}

#[test]
fn merged_junction_and_connectors() {
    let roi = Roi::default();
    let mut s = Scene::new("p");
    // Score 1: opaque (a score below 1 fades the dots too).
    s.lanes
        .lanes
        .push(lane(&[[0.0, 5.0], [0.0, 20.0]], Some(1.0)));
    s.lanes
        .lanes
        .push(lane(&[[2.0, 22.0], [2.0, 40.0]], Some(1.0)));
    s.lanes.association = Some(vec![0.0, 0.8, 0.0, 0.0]);
    let merged = BevStyle {
        grid_metres: None,
        ..BevStyle::predictions()
    };
    let frame = BevFrame::new(&roi, &merged);
    let img = draw_bev(&s, &roi, &merged);
    // Both ends moved to (1, 21): a green start dot on a red end dot.
    assert_eq!(rgb(&img, frame.to_pixel([1.0, 21.0])), palette::START);
    let ring = rgb(&img, frame.to_pixel([1.0, 21.0 + 3.0 / 8.0]));
    assert!(ring[0] > 200 && ring[1] < 90, "{ring:?}");
    // Unmerged, a yellow connector joins the end (0, 20) to the start (2, 22).
    let apart = BevStyle {
        selection: Selection {
            merge_junctions: false,
            ..Selection::predictions()
        },
        ..merged
    };
    let img = draw_bev(&s, &roi, &apart);
    // (1.0625, 21.0625) is the centre of a pixel on the connector's diagonal.
    let mid = rgb(&img, frame.to_pixel([1.0625, 21.0625]));
    assert!(mid[0] > 150 && mid[1] > 120 && mid[2] < 80, "{mid:?}");
}

#[test]
fn far_apart_edges_are_not_merged_into_one_junction() {
    let roi = Roi::default();
    let mut s = Scene::new("p");
    // Three lanes from the ego and one far ahead, all "connected" by a weak model: merged
    // without a limit, every end would move to one point.
    for x in [-4.0, 0.0, 4.0] {
        s.lanes.lanes.push(lane(&[[x, 5.0], [x, 20.0]], Some(1.0)));
    }
    s.lanes
        .lanes
        .push(lane(&[[0.0, 21.0], [0.0, 40.0]], Some(1.0)));
    let mut assoc = vec![0.0; 16];
    for i in 0..3 {
        assoc[i * 4 + 3] = 0.9;
    }
    s.lanes.association = Some(assoc);
    let style = BevStyle {
        grid_metres: None,
        ..BevStyle::predictions()
    };
    let frame = BevFrame::new(&roi, &style);
    let img = draw_bev(&s, &roi, &style);
    // Only lane 1 (end (0, 20), 1 m from lane 3's start) merges: the junction is at their
    // mean (0, 20.5); lanes 0 and 2 (4.1 m away) keep their ends at (-4, 20) and (4, 20).
    assert_eq!(rgb(&img, frame.to_pixel([0.0, 20.5])), palette::START);
    for x in [-4.0, 4.0] {
        let end = rgb(&img, frame.to_pixel([x, 20.0]));
        assert!(end[0] > 200 && end[1] < 90, "end dot at ({x}, 20): {end:?}");
    }
    // Without the limit all four points meet at their mean.
    let unlimited = BevStyle {
        selection: Selection {
            merge_max_gap: None,
            ..Selection::predictions()
        },
        ..style
    };
    let img = draw_bev(&s, &roi, &unlimited);
    let mean_z = (20.0 * 3.0 + 21.0) / 4.0;
    assert_eq!(rgb(&img, frame.to_pixel([0.0, mean_z])), palette::START);
}

#[test]
fn projected_lane_lands_where_the_camera_projects() {
    let cam = camera();
    let h = 1.6;
    let mut s = Scene::new("t");
    let (a, b) = ([-1.8, 6.0], [-1.2, 40.0]);
    s.lanes.lanes.push(lane(&[a, b], None));
    let mut img = RgbImage::from_pixel(800, 448, RgbPixel([90, 90, 90]));
    project_lanes_onto_image(&mut img, &s, &cam, h);
    let at = |p: [f64; 2]| {
        let q = cam.project([p[0], h, p[1]]).expect("in front");
        img.get_pixel(q[0] as u32, q[1] as u32).0
    };
    // A point in the middle of the lane.
    let t = 0.4;
    let mid = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
    assert_eq!(at(mid), palette::lane(0));
    assert_eq!(at(a), palette::START);
    assert_eq!(at(b), palette::END);
    // Far from the lane the image is untouched.
    assert_eq!(img.get_pixel(700, 50).0, [90, 90, 90]);
}

#[test]
fn projection_follows_pitch_and_roll() {
    let cam = camera();
    let ground = Ground {
        height: 1.55,
        pitch: 0.02,
        roll: -0.01,
    };
    let mut s = Scene::new("t");
    let (a, b) = ([3.0, 6.0], [4.0, 30.0]);
    s.lanes.lanes.push(lane(&[a, b], None));
    let mut img = RgbImage::from_pixel(800, 448, RgbPixel([90, 90, 90]));
    let style = OverlayStyle {
        lane_width: Some(4.0),
        ..OverlayStyle::default()
    };
    project_scene_onto_image(&mut img, &s, &cam, &ground, &style);
    let mid = [3.5, 18.0];
    let q = cam.project(ground.camera_point(mid)).expect("in front");
    assert_eq!(img.get_pixel(q[0] as u32, q[1] as u32).0, palette::lane(0));
}

#[test]
fn ground_plane_matches_the_camera_rig() {
    use synth::world::CameraRig;
    let mut rng = geom::Rng::new(7);
    for _ in 0..100 {
        let rig = CameraRig {
            intrinsics: camera(),
            position: [rng.range(-50.0, 50.0), rng.range(-50.0, 50.0)],
            heading: rng.range(-3.0, 3.0),
            height: rng.range(1.2, 2.0),
            pitch: rng.range(-0.05, 0.05),
            roll: rng.range(-0.05, 0.05),
        };
        let ground = Ground {
            height: rig.height,
            pitch: rig.pitch,
            roll: rig.roll,
        };
        let world = [
            rig.position[0] + rng.range(-30.0, 30.0),
            rig.position[1] + rng.range(-30.0, 30.0),
            0.0,
        ];
        let c = rig.world_to_camera(world);
        let lifted = ground.camera_point([c[0], c[2]]);
        assert!((lifted[1] - c[1]).abs() < 1e-9, "{lifted:?} vs {c:?}");
    }
}

#[test]
fn objects_are_outlined_on_the_image() {
    let cam = camera();
    let mut s = Scene::new("t");
    s.objects.push(Object {
        class: "truck".into(),
        center: [0.0, 15.0],
        length: 8.0,
        width: 2.5,
        yaw: std::f64::consts::FRAC_PI_2,
        score: None,
    });
    let mut img = RgbImage::from_pixel(800, 448, RgbPixel([0, 0, 0]));
    let style = OverlayStyle {
        lane_width: Some(4.0),
        ..OverlayStyle::default()
    };
    project_scene_onto_image(&mut img, &s, &cam, &Ground::level(1.6), &style);
    // The near edge's middle (z = 11) projects onto the outline.
    let q = cam.project([0.8, 1.6, 11.0]).expect("in front");
    let px = img.get_pixel(q[0] as u32, q[1] as u32).0;
    assert!(px[0] > 180 && px[1] > 90 && px[2] < 40, "{px:?}");
}

#[test]
fn side_by_side_scales_to_one_height() {
    let cam = RgbImage::new(800, 448);
    let bev = draw_bev(&Scene::new("t"), &Roi::default(), &BevStyle::default());
    let out = side_by_side(&cam, &[bev]);
    assert_eq!(out.dimensions(), (800 + GAP + 448, 448));
}

#[test]
fn pictures_are_deterministic() {
    let mut s = Scene::new("t");
    s.lanes
        .lanes
        .push(lane(&[[-3.0, 2.0], [0.0, 25.0], [8.0, 45.0]], Some(0.7)));
    let style = BevStyle {
        camera: Some(camera()),
        ..BevStyle::predictions()
    };
    let a = draw_bev(&s, &Roi::default(), &style);
    let b = draw_bev(&s, &Roi::default(), &style);
    assert_eq!(a, b);
}

#[test]
fn the_semantic_map_tints_its_cells_by_class() {
    let roi = Roi::default();
    let [rows, cols] = scene::semantic::GRID;
    let n = rows * cols;
    // Two planes: car at 1.0 on the cell of (0, 25.5), bus at 0.5 on the cell of (5, 25.5);
    // the cell of (-5, 25.5) half car, half bus.
    let cell = |p: [f64; 2]| {
        let (r, c) = roi.cell_of(p).expect("inside");
        r * cols + c
    };
    let mut probs = vec![0.0f32; 2 * n];
    probs[cell([0.0, 25.5])] = 1.0;
    // Below the floor: not drawn.
    probs[cell([10.0, 25.5])] = 0.08;
    probs[n + cell([5.0, 25.5])] = 0.5;
    probs[cell([-5.0, 25.5])] = 0.5;
    probs[n + cell([-5.0, 25.5])] = 0.5;
    let map = scene::SemanticMap::from_probabilities(vec!["car".into(), "bus".into()], &probs)
        .expect("valid map");
    let style = BevStyle {
        semantic: Some(&map),
        grid_metres: None,
        ..BevStyle::default()
    };
    let frame = BevFrame::new(&roi, &style);
    let img = draw_bev(&Scene::new("t"), &roi, &style);
    let blend = |base: [u8; 3], colour: [u8; 3], a: f64| -> [f64; 3] {
        std::array::from_fn(|i| f64::from(base[i]) * (1.0 - a) + f64::from(colour[i]) * a)
    };
    let round = |v: [f64; 3]| v.map(|x| x.round() as u8);
    let (car, bus) = (palette::class("car"), palette::class("bus"));
    let a = SEMANTIC_ALPHA;
    assert_eq!(semantic_alpha(1.0), a);
    assert_eq!(semantic_alpha(SEMANTIC_FLOOR), 0.0);
    assert_eq!(
        rgb(&img, frame.to_pixel([0.0, 25.5])),
        round(blend(palette::BACKGROUND, car, a))
    );
    let half = semantic_alpha(0.5);
    assert!((half - a * 0.4 / 0.9).abs() < 1e-12);
    assert_eq!(
        rgb(&img, frame.to_pixel([5.0, 25.5])),
        round(blend(palette::BACKGROUND, bus, half))
    );
    // Classes blend in plane order: car, then bus over it.
    let car_then_bus = blend(palette::BACKGROUND, car, half);
    let mixed: [f64; 3] =
        std::array::from_fn(|i| car_then_bus[i] * (1.0 - half) + f64::from(bus[i]) * half);
    assert_eq!(rgb(&img, frame.to_pixel([-5.0, 25.5])), round(mixed));
    // Elsewhere (and at 0.08) the background, as without a map.
    assert_eq!(rgb(&img, frame.to_pixel([10.0, 25.5])), palette::BACKGROUND);
    let plain = draw_bev(
        &Scene::new("t"),
        &roi,
        &BevStyle {
            grid_metres: None,
            ..BevStyle::default()
        },
    );
    assert_eq!(
        rgb(&plain, frame.to_pixel([0.0, 25.5])),
        palette::BACKGROUND
    );
}
