//! The positional encodings against the flat-world geometry of `geom`.

use std::f64::consts::PI;

use burn::prelude::*;
use model::position::{ABOVE_HORIZON, PositionEncodingConfig, PositionEncodingKind, sine_channel};

const FEAT: [usize; 2] = [28, 50];
const IMAGE: [usize; 2] = [448, 800];

/// The nuScenes-like camera at the 800 x 448 input resolution.
fn camera() -> geom::Pinhole {
    let c = crate::common::camera(false).camera;
    c.scaled(800.0 / 1600.0, 448.0 / 900.0)
}

fn encode(kind: PositionEncodingKind, log: bool, d: usize, heights: &[f32]) -> Vec<f32> {
    let dev = Device::flex();
    let c = camera();
    let b = heights.len();
    let intr: Vec<f32> = (0..b)
        .flat_map(|_| [c.fx, c.fy, c.cx, c.cy].map(|v| v as f32))
        .collect();
    let pe = PositionEncodingConfig::new()
        .with_kind(kind)
        .with_log(log)
        .init(d);
    let out = pe.forward(
        FEAT,
        IMAGE,
        Tensor::from_data(TensorData::new(intr, [b, 4]), &dev),
        Tensor::from_data(TensorData::new(heights.to_vec(), [b]), &dev),
    );
    assert_eq!(out.dims(), [b, d, FEAT[0], FEAT[1]]);
    out.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

fn at(v: &[f32], d: usize, s: usize, c: usize, row: usize, col: usize) -> f64 {
    f64::from(v[((s * d + c) * FEAT[0] + row) * FEAT[1] + col])
}

/// Checks the BEV channels `offset..offset + 2f` of sample `s` at `(row, col)` against the
/// normalised ground coordinates `(t_z, t_x)`.
fn assert_encodes(
    v: &[f32],
    d: usize,
    offset: usize,
    s: usize,
    (row, col): (usize, usize),
    t: [f64; 2],
) {
    let f = (d - offset) / 2;
    for c in 0..f {
        for (half, t) in t.iter().enumerate() {
            let got = at(v, d, s, offset + half * f + c, row, col);
            let want = sine_channel(t * 2.0 * PI, c, f, 1e4);
            assert!(
                (got - want).abs() < 1e-4,
                "channel {} at {row},{col}: {got} vs {want}",
                offset + half * f + c
            );
        }
    }
}

#[test]
fn bev_encoding_is_the_flat_world_ground_point() {
    let heights = [1.51f32, 1.8];
    let d = 32;
    let feat_cam = camera().scaled(50.0 / 800.0, 28.0 / 448.0);
    for log in [true, false] {
        let v = encode(PositionEncodingKind::Bev, log, d, &heights);
        for (s, &h) in heights.iter().enumerate() {
            for (row, col) in [(20, 10), (27, 49), (17, 30), (24, 0)] {
                let [x, z] = feat_cam
                    .ground_point([col as f64, row as f64], f64::from(h))
                    .expect("below the horizon");
                assert!(
                    z < 50.0 && x.abs() < 40.0,
                    "pick pixels inside the limits: {x} {z}"
                );
                let t_z = if log {
                    (1.0 + z).ln() / 51f64.ln()
                } else {
                    z / 50.0
                };
                let t_x = (x + 40.0) / 80.0;
                assert_encodes(&v, d, 0, s, (row, col), [t_z, t_x]);
            }
            // At and above the horizon (cy = 15.3 on the feature map): the constant.
            for (row, col) in [(0, 0), (15, 25), (3, 49)] {
                assert!(
                    feat_cam
                        .ground_point([col as f64, row as f64], f64::from(h))
                        .is_none()
                );
                assert_encodes(&v, d, 0, s, (row, col), [ABOVE_HORIZON; 2]);
            }
        }
        // Beyond z_limit (just below the horizon) the depth is clamped to 50 m.
        let [_, z] = feat_cam
            .ground_point([25.0, 16.0], 1.51)
            .expect("below the horizon");
        assert!(z > 50.0);
        // t_z = 1 either way: ln(1 + 50) / ln(51) or 50 / 50.
        let t_z = 1.0;
        for c in 0..16 {
            let want = sine_channel(t_z * 2.0 * PI, c, 16, 1e4);
            assert!((at(&v, d, 0, c, 16, 25) - want).abs() < 1e-4);
        }
    }
}

#[test]
fn split_is_image_then_bev() {
    let heights = [1.51f32];
    let split = encode(PositionEncodingKind::Split, true, 64, &heights);
    let image = encode(PositionEncodingKind::Image, true, 32, &heights);
    let bev = encode(PositionEncodingKind::Bev, true, 32, &heights);
    let plane = FEAT[0] * FEAT[1];
    assert_eq!(split[..32 * plane], image[..]);
    assert_eq!(split[32 * plane..], bev[..]);
    // The image half does not depend on the camera, the BEV half does.
    let other = encode(PositionEncodingKind::Split, true, 64, &[2.5]);
    assert_eq!(other[..32 * plane], split[..32 * plane]);
    assert_ne!(other[32 * plane..], split[32 * plane..]);
}
