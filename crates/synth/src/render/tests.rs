//! The renderer's contract: determinism, occlusion, the horizon, and the projection the
//! ground truth relies on.

use geom::Rng;

use super::fixtures::{self, object};
use super::*;
use crate::world::{Marking, MarkingStyle, SurfaceKind};

fn pixel(out: &Rendered, u: u32, v: u32) -> [u8; 3] {
    out.image.get_pixel(u, v).0
}

fn luma(p: [u8; 3]) -> f64 {
    (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
}

/// The world direction of the ray through pixel `(u, v)`, from the rig's own transform.
fn ray(rig: &CameraRig, u: f64, v: f64) -> [f64; 3] {
    let c = rig.intrinsics;
    let a = (u - c.cx) / c.fx;
    let b = (v - c.cy) / c.fy;
    let p = rig.camera_to_world([a, b, 1.0]);
    let o = rig.camera_to_world([0.0, 0.0, 0.0]);
    [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let world = fixtures::straight_road();
    let rig = fixtures::straight_road_rig(200, 112);
    let cfg = RenderConfig::default();
    let a = render(&world, &rig, &cfg, &mut Rng::new(5));
    let b = render(&world, &rig, &cfg, &mut Rng::new(5));
    assert_eq!(a.image.as_raw(), b.image.as_raw());
    let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.depth), bits(&b.depth));
    let c = render(&world, &rig, &cfg, &mut Rng::new(6));
    assert_ne!(a.image.as_raw(), c.image.as_raw());
    // The rng advances by the same number of draws whatever the world.
    let (mut r1, mut r2) = (Rng::new(9), Rng::new(9));
    render(&world, &rig, &cfg, &mut r1);
    render(&fixtures::empty(SurfaceKind::Grass), &rig, &cfg, &mut r2);
    assert_eq!(r1.next_u64(), r2.next_u64());
}

#[test]
fn a_box_in_front_occludes_the_box_behind() {
    let mut rig = fixtures::rig(200, 112);
    rig.pitch = 0.0;
    let mut near = object("box", [10.0, 0.0], 0.0, [220, 20, 20]);
    near.width = 2.0;
    near.height = 2.0;
    let near_again = near.clone();
    let mut far = object("box", [20.0, 0.0], 0.0, [20, 20, 220]);
    far.width = 6.0;
    far.height = 4.0;
    let mut world = fixtures::empty(SurfaceKind::Asphalt);
    world.objects = vec![far.clone(), near];
    let cfg = RenderConfig::plain();
    let out = render(&world, &rig, &cfg, &mut Rng::new(1));
    let (cu, cv) = (100u32, 56u32);
    let at = |o: &Rendered, u: u32, v: u32| o.depth[(v * 200 + u) as usize];
    // The near box's front face is at x = 9.5, the far one's at 19.5.
    assert!(
        (at(&out, cu, cv) - 9.5).abs() < 1e-3,
        "{}",
        at(&out, cu, cv)
    );
    let p = pixel(&out, cu, cv);
    assert!(p[0] > 2 * p[2], "near box is red: {p:?}");
    // 2.4 m to the side at the far box (3 m half width) is 1.17 m at the near one (1 m).
    let side = cu + (2.4 / 19.5 * rig.intrinsics.fx).round() as u32;
    assert!(
        (at(&out, side, cv) - 19.5).abs() < 1e-3,
        "{}",
        at(&out, side, cv)
    );
    let p = pixel(&out, side, cv);
    assert!(p[2] > 2 * p[0], "far box is blue: {p:?}");
    // Without the near box, the far one shows.
    world.objects = vec![far];
    let out = render(&world, &rig, &cfg, &mut Rng::new(1));
    assert!((at(&out, cu, cv) - 19.5).abs() < 1e-3);
    // Insertion order does not matter.
    let mut swapped = world.clone();
    swapped.objects.push(near_again);
    swapped.objects.reverse();
    let out = render(&swapped, &rig, &cfg, &mut Rng::new(1));
    assert!((at(&out, cu, cv) - 9.5).abs() < 1e-3);
}

/// The first row, from the top, whose pixel in column `u` sees the ground.
fn first_ground_row(out: &Rendered, width: u32, u: u32) -> Option<u32> {
    (0..out.depth.len() as u32 / width).find(|&v| out.depth[(v * width + u) as usize].is_finite())
}

#[test]
fn the_horizon_follows_pitch_and_roll() {
    let world = fixtures::empty(SurfaceKind::Grass);
    let cfg = RenderConfig::plain();
    let (w, h) = (200, 112);
    let mut rows = Vec::new();
    for pitch in [-0.03, 0.0, 0.02, 0.05] {
        let mut rig = fixtures::rig(w, h);
        rig.pitch = pitch;
        let out = render(&world, &rig, &cfg, &mut Rng::new(2));
        let row = first_ground_row(&out, w, 100).expect("ground visible");
        let c = rig.intrinsics;
        let horizon = c.cy - c.fy * f64::tan(pitch);
        // The first pixel centre strictly below the horizon.
        assert_eq!(f64::from(row), horizon.floor() + 1.0, "pitch {pitch}");
        rows.push(row);
    }
    assert!(rows.windows(2).all(|r| r[1] < r[0]), "{rows:?}");
    // Roll: every column's horizon agrees with the rig's own rays.
    let mut rig = fixtures::rig(w, h);
    rig.pitch = 0.02;
    rig.roll = 0.06;
    let out = render(&world, &rig, &cfg, &mut Rng::new(2));
    let left = first_ground_row(&out, w, 0).expect("ground");
    let right = first_ground_row(&out, w, w - 1).expect("ground");
    assert!(left.abs_diff(right) >= 8, "{left} {right}");
    for u in (0..w).step_by(7) {
        let v = first_ground_row(&out, w, u).expect("ground");
        assert!(ray(&rig, f64::from(u), f64::from(v))[2] < 0.0);
        assert!(v == 0 || ray(&rig, f64::from(u), f64::from(v - 1))[2] >= 0.0);
    }
}

#[test]
fn depth_is_infinite_for_sky_and_the_camera_z_of_the_ground_elsewhere() {
    let world = fixtures::empty(SurfaceKind::Grass);
    let mut rig = fixtures::rig(200, 112);
    rig.pitch = 0.03;
    rig.roll = -0.02;
    rig.heading = 1.1;
    rig.position = [12.0, -4.0];
    let out = render(&world, &rig, &RenderConfig::default(), &mut Rng::new(3));
    let c = rig.intrinsics;
    let mut sky = 0;
    for v in 0..c.height {
        for u in 0..c.width {
            let d = out.depth[(v * c.width + u) as usize];
            let r = ray(&rig, f64::from(u), f64::from(v));
            if d.is_infinite() {
                sky += 1;
                assert!(r[2] >= 0.0, "sky pixel ({u}, {v}) looks down");
            } else {
                let a = (f64::from(u) - c.cx) / c.fx;
                let b = (f64::from(v) - c.cy) / c.fy;
                let p = rig.camera_to_world([a * f64::from(d), b * f64::from(d), f64::from(d)]);
                assert!(
                    p[2].abs() < 1e-5 * f64::from(d).max(1.0),
                    "({u}, {v}): {p:?}"
                );
            }
        }
    }
    assert!(sky > 1000 && sky < 200 * 112 - 1000, "{sky}");
    assert!(out.depth[..200].iter().all(|d| d.is_infinite()));
    assert!(out.depth[200 * 111..].iter().all(|d| d.is_finite()));
}

#[test]
fn a_marking_lands_where_the_projection_says() {
    let mut rig = fixtures::rig(400, 224);
    rig.position = [5.0, 3.0];
    rig.heading = 0.4;
    rig.pitch = 0.03;
    rig.roll = 0.02;
    let (s, c) = rig.heading.sin_cos();
    let forward = [c, s];
    let right = [s, -c];
    for (ahead, side) in [(7.0, 1.0), (9.0, -2.5), (6.0, 0.0)] {
        let p = [
            rig.position[0] + ahead * forward[0] + side * right[0],
            rig.position[1] + ahead * forward[1] + side * right[1],
        ];
        // A 0.6 m x 0.6 m square of paint centred on p: a stop line 0.6 m long, 0.6 wide.
        let a = [p[0] - 0.3 * right[0], p[1] - 0.3 * right[1]];
        let b = [p[0] + 0.3 * right[0], p[1] + 0.3 * right[1]];
        let mut world = fixtures::empty(SurfaceKind::Asphalt);
        world.markings.push(Marking {
            polyline: vec![a, b],
            style: MarkingStyle::StopLine,
            width: 0.6,
            yellow: false,
        });
        // No haze: the far ground keeps the asphalt colour.
        let cfg = RenderConfig {
            fog_distance: [1e7, 1e7],
            ..RenderConfig::plain()
        };
        let out = render(&world, &rig, &cfg, &mut Rng::new(4));
        let bare = render(
            &fixtures::empty(SurfaceKind::Asphalt),
            &rig,
            &cfg,
            &mut Rng::new(4),
        );
        let uv = rig
            .intrinsics
            .project(rig.world_to_camera([p[0], p[1], 0.0]))
            .expect("in front");
        let (pu, pv) = (uv[0].round() as u32, uv[1].round() as u32);
        assert!(
            luma(pixel(&out, pu, pv)) > luma(pixel(&bare, pu, pv)) + 50.0,
            "paint at {uv:?}"
        );
        // The centroid of what the paint changed is the projected point (up to the
        // perspective's slight pull towards the square's near half, about 0.3 px here).
        let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
        for v in 0..224 {
            for u in 0..400 {
                let excess = luma(pixel(&out, u, v)) - luma(pixel(&bare, u, v));
                su += excess * f64::from(u);
                sv += excess * f64::from(v);
                n += excess;
            }
        }
        let centroid = [su / n, sv / n];
        assert!(
            (centroid[0] - uv[0]).abs() < 0.4 && (centroid[1] - uv[1]).abs() < 0.4,
            "centroid {centroid:?} vs projection {uv:?}"
        );
    }
}

#[test]
fn far_thin_paint_fades_but_keeps_its_integral() {
    // A 0.12 m line across the view: near it is solid paint, far its rows are thinner than
    // a pixel and it must fade (coverage), not vanish or flicker to full paint.
    let mut rig = fixtures::rig(400, 224);
    rig.pitch = 0.0;
    let cfg = RenderConfig {
        fog_distance: [1e7, 1e7],
        ..RenderConfig::plain()
    };
    let f = rig.intrinsics.fx;
    let across = |x: f64, width: f64| Marking {
        polyline: vec![[x, -3.0], [x, 3.0]],
        style: MarkingStyle::StopLine,
        width,
        yellow: false,
    };
    let bare = render(
        &fixtures::empty(SurfaceKind::Asphalt),
        &rig,
        &cfg,
        &mut Rng::new(6),
    );
    let excess_rows = |x: f64, width: f64| {
        let mut world = fixtures::empty(SurfaceKind::Asphalt);
        world.markings.push(across(x, width));
        let out = render(&world, &rig, &cfg, &mut Rng::new(6));
        // Per row, the paint's excess brightness averaged over 40 central columns.
        (0..224u32)
            .map(|v| {
                (180..220u32)
                    .map(|u| luma(pixel(&out, u, v)) - luma(pixel(&bare, u, v)))
                    .sum::<f64>()
                    / 40.0
            })
            .collect::<Vec<f64>>()
    };
    let max = |r: &[f64]| r.iter().copied().fold(0.0, f64::max);
    // Full paint contrast: a wide band near the camera.
    let full = max(&excess_rows(5.0, 1.0));
    assert!(full > 40.0, "{full}");
    let near = excess_rows(5.0, 0.12);
    assert!(max(&near) > 0.8 * full, "near {} vs {full}", max(&near));
    // At 25 m the line covers 0.12 * f * h / z^2 = 0.1 rows.
    let far = excess_rows(25.0, 0.12);
    let rows = 0.12 * f * rig.height / 625.0;
    let integral = far.iter().sum::<f64>() / full;
    assert!(max(&far) < 0.5 * full, "far peak {} vs {full}", max(&far));
    assert!(
        integral > 0.8 * rows && integral < 1.2 * rows,
        "far integral {integral} rows vs {rows}"
    );
}

#[test]
fn a_box_reaching_behind_the_camera_is_clipped_at_the_near_plane() {
    let rig = fixtures::rig(200, 112);
    let mut bus = object("box", [0.5, -2.0], 0.0, [200, 200, 40]);
    bus.length = 12.0;
    bus.width = 1.6;
    bus.height = 3.0;
    let mut world = fixtures::empty(SurfaceKind::Asphalt);
    world.objects = vec![bus];
    let out = render(&world, &rig, &RenderConfig::plain(), &mut Rng::new(5));
    // The bus's left side (1.2 m to the right of the camera) fills the right edge.
    let d = out.depth[(56 * 200 + 199) as usize];
    assert!(d.is_finite() && d > 0.0 && d < 2.0, "{d}");
    assert!(out.depth.iter().all(|&d| d > 0.0));
}

#[test]
fn supersampling_keeps_the_geometry() {
    let world = fixtures::straight_road();
    let rig = fixtures::straight_road_rig(80, 45);
    let cfg = RenderConfig {
        supersample: 2,
        ..RenderConfig::plain()
    };
    let out = render(&world, &rig, &cfg, &mut Rng::new(8));
    assert_eq!(out.image.dimensions(), (80, 45));
    let one = render(&world, &rig, &RenderConfig::plain(), &mut Rng::new(8));
    // About the same sky, and the bottom row's depth is close.
    let sky = |r: &Rendered| r.depth.iter().filter(|d| d.is_infinite()).count() as f64;
    assert!(
        (sky(&out) - sky(&one)).abs() < 0.05 * sky(&one),
        "{} {}",
        sky(&out),
        sky(&one)
    );
    let (a, b) = (out.depth[80 * 44 + 40], one.depth[80 * 44 + 40]);
    assert!((a - b).abs() < 0.1 * b, "{a} {b}");
}

#[test]
fn the_road_scene_has_road_colours_where_expected() {
    let world = fixtures::straight_road();
    let rig = fixtures::straight_road_rig(200, 112);
    let out = render(&world, &rig, &RenderConfig::plain(), &mut Rng::new(10));
    // The ego lane 7 m ahead (projected) is grey asphalt, not grass-green.
    let p = [7.0, -1.75, 0.0];
    let uv = rig
        .intrinsics
        .project(rig.world_to_camera(p))
        .expect("ahead");
    let c = pixel(&out, uv[0].round() as u32, uv[1].round() as u32);
    let spread = c.iter().max().copied().unwrap_or(0) - c.iter().min().copied().unwrap_or(0);
    assert!(spread < 30, "asphalt is grey: {c:?}");
    // The yellow centre line 6 m ahead is yellow (red and green above blue).
    let uv = rig
        .intrinsics
        .project(rig.world_to_camera([6.0, 0.075 + 0.06, 0.0]))
        .expect("ahead");
    let c = pixel(&out, uv[0].round() as u32, uv[1].round() as u32);
    assert!(c[0] > c[2] + 30 && c[1] > c[2] + 15, "yellow paint: {c:?}");
}

#[test]
fn config_validation_and_jpeg() {
    assert!(RenderConfig::default().validate().is_ok());
    assert!(RenderConfig::plain().validate().is_ok());
    let bad = RenderConfig {
        supersample: 0,
        ..RenderConfig::default()
    };
    assert!(bad.validate().is_err());
    let bad = RenderConfig {
        fog_distance: [500.0, 100.0],
        ..RenderConfig::default()
    };
    assert!(bad.validate().is_err());
    let out = render(
        &fixtures::intersection(),
        &fixtures::intersection_rig(64, 36),
        &RenderConfig::default(),
        &mut Rng::new(1),
    );
    let jpeg = encode_jpeg(&out.image, 90).expect("encodes");
    let back = image::load_from_memory(&jpeg).expect("decodes").to_rgb8();
    assert_eq!(back.dimensions(), (64, 36));
    assert!(encode_jpeg(&RgbImage::new(0, 0), 90).is_err());
}
