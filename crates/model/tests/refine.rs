//! The refinement net's pieces against the geometry they must agree with: the box renderer
//! against `geom::rasterise_convex` (the evaluation's box masks), the BEV warp against the
//! flat-world projection, and the net's shapes, probabilities and checkpoint.

use burn::prelude::*;
use geom::{BevBox, Pinhole, Point, Rng, Roi, Spans};
use model::refine::{
    self, COARSE, FINE, RefineConfig, RefineInput, ScoredBox, WarpCamera, bev_cell_centre,
    render_boxes, render_objects, warp_to_bev,
};
use model::{BoxParams, ObjectOutput, SampleCamera, StsuConfig, StsuInput};

/// The evaluation's cells of a metric box, computed here without the model crate.
fn eval_cells(b: &BevBox, roi: &Roi) -> Spans {
    let px: Vec<Point> = b
        .corners()
        .iter()
        .map(|&c| roi.metres_to_pixel(c))
        .collect();
    geom::rasterise_convex(&px, roi.rows(), roi.cols())
}

/// A random box: centres up to 3 m outside the ROI, car- to bus-sized or pedestrian-sized.
fn random_box(rng: &mut Rng) -> BevBox {
    let center = [rng.range(-28.0, 28.0), rng.range(-2.0, 53.0)];
    let length = rng.range(0.4, 12.0);
    let width = rng.range(0.3, 3.0);
    BevBox::new(center, length, width, rng.range(0.0, std::f64::consts::PI))
}

fn one_hot(class: usize, channels: usize) -> Vec<f32> {
    (0..channels)
        .map(|c| if c == class { 1.0 } else { 0.0 })
        .collect()
}

#[test]
fn one_hot_boxes_render_exactly_the_rasterised_cells() {
    let roi = Roi::default();
    let (rows, cols) = (roi.rows(), roi.cols());
    let channels = 7;
    let mut rng = Rng::new(11);
    let mut covered = 0;
    for _ in 0..200 {
        let b = random_box(&mut rng);
        let class = rng.int(0, channels - 1);
        let boxes = [ScoredBox {
            params: BoxParams::from_metres(&b, &roi),
            probs: one_hot(class, channels),
        }];
        let map = render_boxes(&boxes, channels, &roi);
        let cells = eval_cells(&b, &roi);
        covered += cells.area();
        for c in 0..channels {
            for r in 0..rows {
                for k in 0..cols {
                    let want = if c == class && cells.contains(r, k) {
                        1.0
                    } else {
                        0.0
                    };
                    assert_eq!(map[(c * rows + r) * cols + k], want, "{b:?} class {class}");
                }
            }
        }
    }
    assert!(covered > 10_000, "the boxes cover cells: {covered}");
}

#[test]
fn several_boxes_are_summed_per_class_and_clipped() {
    let roi = Roi::default();
    let (rows, cols) = (roi.rows(), roi.cols());
    let channels = 4;
    let mut rng = Rng::new(5);
    let boxes: Vec<(BevBox, usize)> = (0..30)
        .map(|i| {
            let b = BevBox::new(
                [rng.range(-10.0, 10.0), rng.range(5.0, 25.0)],
                rng.range(2.0, 10.0),
                rng.range(1.0, 3.0),
                rng.range(0.0, 3.0),
            );
            (b, i % 3)
        })
        .collect();
    let scored: Vec<ScoredBox> = boxes
        .iter()
        .map(|(b, c)| ScoredBox {
            params: BoxParams::from_metres(b, &roi),
            probs: one_hot(*c, channels),
        })
        .collect();
    let map = render_boxes(&scored, channels, &roi);
    let masks: Vec<(Spans, usize)> = boxes
        .iter()
        .map(|(b, c)| (eval_cells(b, &roi), *c))
        .collect();
    let mut overlaps = 0;
    for c in 0..channels {
        for r in 0..rows {
            for k in 0..cols {
                let n = masks
                    .iter()
                    .filter(|(m, class)| *class == c && m.contains(r, k))
                    .count();
                overlaps += usize::from(n > 1);
                let want = if n > 0 { 1.0 } else { 0.0 };
                assert_eq!(map[(c * rows + r) * cols + k], want);
            }
        }
    }
    assert!(overlaps > 0, "some boxes overlap, so clipping is exercised");

    // Soft probabilities: two identical boxes of [0.6, 0.1, 0.0, 0.3] give 1.0 (clipped from
    // 1.2), 0.2, 0 and 0.6 on their cells.
    let b = BevBox::new([0.0, 10.0], 4.0, 2.0, 0.3);
    let soft = ScoredBox {
        params: BoxParams::from_metres(&b, &roi),
        probs: vec![0.6, 0.1, 0.0, 0.3],
    };
    let map = render_boxes(&[soft.clone(), soft], channels, &roi);
    let cells = eval_cells(&b, &roi);
    let (r, c0, _) = cells.iter().nth(cells.iter().count() / 2).expect("a run");
    let at = |c: usize| map[(c * rows + r as usize) * cols + c0 as usize];
    assert_eq!(at(0), 1.0);
    assert!((at(1) - 0.2).abs() < 1e-6);
    assert_eq!(at(2), 0.0);
    assert!((at(3) - 0.6).abs() < 1e-6);
    let total: f32 = map.iter().sum();
    assert!((total - cells.area() as f32 * 1.8).abs() < 1e-2 * cells.area() as f32);
}

#[test]
fn render_objects_keeps_the_boxes_that_score_and_renders_no_object_too() {
    let dev = Device::flex();
    let roi = Roi::default();
    let (rows, cols) = (roi.rows(), roi.cols());
    // Two queries, three classes + no object: query 0 is a confident class-1 box,
    // query 1 is "no object" (real-class scores about 0.0003, below 0.3).
    let logits = Tensor::<3>::from_floats([[[0.0, 10.0, 0.0, 0.0], [0.0, 0.0, 0.0, 9.0]]], &dev);
    let car = BevBox::new([2.0, 12.0], 4.5, 1.9, 0.4);
    let p = BoxParams::from_metres(&car, &roi)
        .to_array()
        .map(|v| v as f32);
    let other = BoxParams::from_metres(&BevBox::new([-8.0, 30.0], 4.0, 2.0, 1.0), &roi)
        .to_array()
        .map(|v| v as f32);
    let boxes = Tensor::<3>::from_floats([[p, other]], &dev);
    let out = ObjectOutput { logits, boxes };
    let map: Vec<f32> = render_objects(&out, &roi, 0.3, &dev)
        .into_data()
        .try_to_vec()
        .expect("f32");
    assert_eq!(map.len(), 4 * rows * cols);
    let cells = eval_cells(&car, &roi);
    let plane = |c: usize| &map[c * rows * cols..(c + 1) * rows * cols];
    let sum = |c: usize| plane(c).iter().map(|&v| f64::from(v)).sum::<f64>();
    // softmax([0, 10, 0, 0]): 0.99986 for class 1, 4.5e-5 for each other channel.
    let p1 = 1.0 / (1.0 + 3.0 * (-10.0f64).exp());
    assert!(
        (sum(1) - p1 * cells.area() as f64).abs() < 1e-3,
        "{}",
        sum(1)
    );
    assert!(sum(3) > 0.0, "the no-object channel is rendered");
    assert!((sum(3) - (1.0 - p1) / 3.0 * cells.area() as f64).abs() < 1e-4);
    for (i, &v) in plane(1).iter().enumerate() {
        assert_eq!(v > 0.0, cells.contains(i / cols, i % cols), "cell {i}");
    }
}

/// A camera at the tiny model's input size (112 x 64) whose principal point is chosen so
/// that the BEV point `target` projects exactly onto image pixel `pixel`.
fn camera_through(target: Point, pixel: Point, height: f64) -> WarpCamera {
    let (fx, fy) = (60.0, 60.0);
    let [x, z] = target;
    WarpCamera {
        camera: Pinhole {
            fx,
            fy,
            cx: pixel[0] - fx * x / z,
            cy: pixel[1] - fy * height / z,
            width: 112,
            height: 64,
        },
        height,
    }
}

#[test]
fn a_feature_at_the_projected_pixel_lands_in_its_bev_cell() {
    let dev = Device::flex();
    let roi = Roi::default();
    let size = [64, 112];
    for (factor, stride) in [(COARSE, 16), (FINE, 4)] {
        let [hf, wf] = size.map(|n| n / stride);
        let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
        for (cell, feature) in [((30, 21), (2, 3)), ((7, 40), (1, 5))] {
            let (i, j) = (cell.0 * COARSE / factor, cell.1 * COARSE / factor);
            let (a, b) = feature;
            // Feature cell (row a, col b) is centred on image pixel stride * k + (stride - 1) / 2.
            let centre = |k: usize| (stride * k) as f64 + (stride as f64 - 1.0) / 2.0;
            let target = bev_cell_centre(&roi, factor, i, j);
            let cam = camera_through(target, [centre(b), centre(a)], 1.6);
            let mut delta = vec![0.0f32; hf * wf];
            delta[a * wf + b] = 1.0;
            let features = Tensor::<4>::from_data(TensorData::new(delta, [1, 1, hf, wf]), &dev);
            let warped: Vec<f32> = warp_to_bev(features, &[cam], size, &roi, factor)
                .into_data()
                .try_to_vec()
                .expect("f32");
            assert_eq!(warped.len(), rows * cols);
            let at = warped[i * cols + j];
            assert!(
                (at - 1.0).abs() < 1e-5,
                "factor {factor}: {at} at ({i}, {j})"
            );
            let max = warped.iter().copied().fold(f32::MIN, f32::max);
            assert!(max <= at + 1e-6, "the delta's own cell holds the peak");
            // Far from that pixel nothing is seen.
            assert_eq!(warped[0], 0.0);
        }
    }
}

#[test]
fn the_warp_samples_every_cell_at_its_flat_world_projection() {
    let dev = Device::flex();
    let roi = Roi::default();
    let size = [64usize, 112usize];
    let height = 1.5;
    let cam = WarpCamera {
        camera: Pinhole {
            fx: 70.0,
            fy: 70.0,
            cx: 55.5,
            cy: 30.0,
            width: 112,
            height: 64,
        },
        height,
    };
    for (factor, stride) in [(COARSE, 16), (FINE, 4)] {
        let [hf, wf] = size.map(|n| n / stride);
        // Channel 0: the image u of each feature cell's centre; channel 1: its v. Bilinear
        // sampling of a linear ramp is exact between the first and the last centre.
        let centre = |k: usize| (stride * k) as f32 + (stride as f32 - 1.0) / 2.0;
        let mut ramp = Vec::with_capacity(2 * hf * wf);
        ramp.extend((0..hf).flat_map(|_| (0..wf).map(centre)));
        ramp.extend((0..hf).flat_map(|a| (0..wf).map(move |_| centre(a))));
        let features = Tensor::<4>::from_data(TensorData::new(ramp, [1, 2, hf, wf]), &dev);
        let warped: Vec<f32> = warp_to_bev(features, &[cam], size, &roi, factor)
            .into_data()
            .try_to_vec()
            .expect("f32");
        let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
        let (mut inside, mut outside) = (0, 0);
        let (lo, hi_u, hi_v) = (
            centre(0) as f64,
            centre(wf - 1) as f64,
            centre(hf - 1) as f64,
        );
        for i in 0..rows {
            for j in 0..cols {
                let [x, z] = bev_cell_centre(&roi, factor, i, j);
                let [u, v] = cam.camera.project([x, height, z]).expect("in front");
                let (wu, wv) = (warped[i * cols + j], warped[(rows + i) * cols + j]);
                if (lo..=hi_u).contains(&u) && (lo..=hi_v).contains(&v) {
                    inside += 1;
                    assert!(
                        (f64::from(wu) - u).abs() < 2e-3,
                        "u {wu} vs {u} at ({i}, {j})"
                    );
                    assert!(
                        (f64::from(wv) - v).abs() < 2e-3,
                        "v {wv} vs {v} at ({i}, {j})"
                    );
                } else if !((-0.5..111.5).contains(&u) && (-0.5..63.5).contains(&v)) {
                    outside += 1;
                    assert_eq!((wu, wv), (0.0, 0.0), "outside the image at ({i}, {j})");
                }
            }
        }
        assert!(
            inside > 100 && outside > 100,
            "{inside} inside, {outside} outside"
        );
    }
}

fn tiny_batch(dev: &Device) -> (StsuInput, model::Stsu, RefineConfig) {
    dev.seed(3);
    let cfg = StsuConfig::tiny();
    let net = cfg.init(dev);
    let [h, w] = cfg.input_size;
    let images = Tensor::<4>::random(
        [2, 3, h, w],
        burn::tensor::Distribution::Uniform(0.0, 1.0),
        dev,
    );
    let camera = Pinhole {
        fx: 1266.0,
        fy: 1266.0,
        cx: 816.0,
        cy: 491.0,
        width: 1600,
        height: 900,
    };
    let cams = [
        SampleCamera {
            camera,
            height: 1.5,
            left_hand_traffic: false,
        },
        SampleCamera {
            camera,
            height: 1.7,
            left_hand_traffic: true,
        },
    ];
    let refine_cfg = RefineConfig::tiny().with_min_score(0.0);
    (StsuInput::new(images, &cams), net, refine_cfg)
}

#[test]
fn tiny_net_shapes_probabilities_and_checkpoint_round_trip() {
    let dev = Device::flex();
    let (input, net, cfg) = tiny_batch(&dev);
    let (out, maps) = net.forward_with_features(input.clone());
    assert_eq!(maps.head.dims(), [2, 32, 4, 7]);
    assert_eq!(maps.low_level.dims()[2..], [16, 28]);
    let refine_in = RefineInput::new(&cfg, &out.objects, &maps, &input);
    assert_eq!(refine_in.boxes.dims(), [2, 7, 196, 200]);
    assert_eq!(refine_in.features.dims(), [2, 32, 49, 50]);
    assert_eq!(refine_in.skip.dims()[2..], [98, 100]);
    let boxes_sum = refine_in.boxes.clone().sum().into_scalar::<f32>();
    assert!(boxes_sum > 0.0, "min_score 0 renders every box");

    let refine_net = cfg.init(&dev);
    let logits = refine_net.forward(refine_in.clone());
    assert_eq!(logits.dims(), [2, 7, 196, 200]);
    let probs = refine_net.probabilities(refine_in.clone());
    let per_cell = probs.sum_dim(1);
    let err = (per_cell - 1.0).abs().max().into_scalar::<f32>();
    assert!(err < 1e-5, "{err}");

    // Without coordinates or the shortcut the net still builds and runs.
    let plain = cfg
        .clone()
        .with_coords(false)
        .with_box_shortcut(false)
        .init(&dev);
    assert_eq!(plain.forward(refine_in.clone()).dims(), [2, 7, 196, 200]);

    let dir = tempfile::tempdir().expect("temp dir");
    refine::save(dir.path(), &refine_net, &cfg).expect("save");
    assert!(refine::exists(dir.path()));
    let (back, back_cfg) = refine::load(dir.path(), &dev).expect("load");
    assert_eq!(back_cfg.hidden, cfg.hidden);
    let diff = (back.forward(refine_in) - logits)
        .abs()
        .max()
        .into_scalar::<f32>();
    assert_eq!(diff, 0.0);

    // Weights of another width do not load, and the message lists the shapes.
    let wide = cfg.clone().with_hidden(16);
    refine::save(dir.path(), &wide.init(&dev), &cfg).expect("save mismatched");
    let err = refine::load(dir.path(), &dev)
        .expect_err("mismatch")
        .to_string();
    assert!(err.contains("shape mismatch"), "{err}");
    let missing = refine::load(&dir.path().join("nope"), &dev).expect_err("missing");
    assert!(missing.to_string().contains("nope"), "{missing}");
}

/// The reference code's box rendering for its refinement net (`get_selected_objects`): an
/// axis-aligned box of the normalised frame covers the cells its rounded corners span on
/// the 49 x 50 grid, with its probabilities, clipped where boxes overlap.
#[test]
fn reference_boxes_render_their_rounded_corners_on_the_coarse_grid() {
    // u 0.5, w 0.5, long 0.2 (across), short 0.1 (in depth), angle 0.
    let corners = refine::reference_corners([0.5, 0.5, 0.2, 0.1, 0.0]);
    let close = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6;
    // [column, row] fractions, row 0 the far edge: the corner "up" is c + long / 2 + short / 2.
    assert!(close(corners[0], [0.6, 0.45]), "{corners:?}");
    assert!(close(corners[2], [0.4, 0.55]), "{corners:?}");
    let probs = vec![0.25, 0.5, 0.25];
    let b = ScoredBox {
        params: BoxParams::from_array([0.5, 0.5, 0.2, 0.1, 0.0]),
        probs: probs.clone(),
    };
    let grid = [49, 50];
    let map = refine::render_boxes_reference(std::slice::from_ref(&b), 3, grid);
    assert_eq!(map.len(), 3 * 49 * 50);
    // Columns 0.4 x 50 = 20 .. 0.6 x 50 = 30; rows round(0.45 x 49 = 22.05) = 22 ..
    // round(0.55 x 49 = 26.95) = 27, outline included (cv2.fillConvexPoly).
    for c in 0..3 {
        for r in 0..49 {
            for k in 0..50 {
                let inside = (22..=27).contains(&r) && (20..=30).contains(&k);
                let want = if inside { probs[c] } else { 0.0 };
                assert_eq!(
                    map[(c * 49 + r) * 50 + k],
                    want,
                    "channel {c}, cell ({r}, {k})"
                );
            }
        }
    }
    // Three of the same box: 0.75, 1.5 -> 1 (clipped), 0.75.
    let map = refine::render_boxes_reference(&[b.clone(), b.clone(), b], 3, grid);
    let at = |c: usize| map[(c * 49 + 24) * 50 + 25];
    assert_eq!([at(0), at(1), at(2)], [0.75, 1.0, 0.75]);
}

/// The reference code's `Resampler` grid: ground points at cell corners from 2 m beyond the
/// far edge, projected at the fixed 1.7 m and normalised as `2 u / W - 1`, clamped.
#[test]
fn reference_warp_grid_is_the_resamplers() {
    let roi = Roi::default();
    let cam = WarpCamera {
        camera: Pinhole {
            fx: 633.2,
            fy: 629.8,
            cx: 408.1,
            cy: 244.6,
            width: 800,
            height: 448,
        },
        height: 1.7,
    };
    for factor in [COARSE, FINE] {
        let g = refine::reference_warp_grid(&roi, factor, &cam, [448, 800]);
        let (rows, cols) = (roi.rows() / factor, roi.cols() / factor);
        assert_eq!(g.len(), rows * cols * 2);
        let step = factor as f64 * 0.25;
        for (i, j) in [(0, 0), (0, cols - 1), (rows - 1, 0), (rows / 2, cols / 3)] {
            let (x, z) = (-25.0 + j as f64 * step, 52.0 - i as f64 * step);
            let u = 633.2 * x / z + 408.1;
            let v = 629.8 * 1.7 / z + 244.6;
            let want = [
                (2.0 * u / 800.0 - 1.0).clamp(-1.1, 1.1),
                (2.0 * v / 448.0 - 1.0).clamp(-1.1, 1.1),
            ];
            let got = [g[(i * cols + j) * 2], g[(i * cols + j) * 2 + 1]];
            for (a, b) in got.iter().zip(want) {
                assert!(
                    (f64::from(*a) - b).abs() < 1e-6,
                    "factor {factor} cell ({i}, {j}): {got:?} vs {want:?}"
                );
            }
        }
        // The nearest row's left cell sees past the image's left edge: clamped.
        let near_left = g[((rows - 1) * cols) * 2];
        assert_eq!(near_left, -1.1);
    }
}

/// The reference code's refinement net on the reference's inputs: boxes on the coarse grid,
/// the camera height fixed, and a sample without any box left unrefined (all background).
#[test]
fn reference_inputs_refine_only_samples_with_boxes() {
    let dev = Device::flex();
    let (input, net, _) = tiny_batch(&dev);
    let (out, maps) = net.forward_with_features(input.clone());
    let cfg = RefineConfig::tiny()
        .with_box_shortcut(false)
        .with_inputs(refine::RefineInputs::StsuReference)
        .with_fixed_camera_height(Some(1.7))
        .with_min_score(0.0);
    assert_eq!(cfg.validate(), Ok(()));
    assert!(cfg.clone().with_box_shortcut(true).validate().is_err());
    assert!(
        cfg.clone()
            .with_fixed_camera_height(Some(-1.0))
            .validate()
            .is_err()
    );
    let refine_in = RefineInput::new(&cfg, &out.objects, &maps, &input);
    assert_eq!(refine_in.boxes.dims(), [2, 7, 49, 50]);
    assert_eq!(refine_in.features.dims(), [2, 32, 49, 50]);
    assert_eq!(refine_in.skip.dims()[2..], [98, 100]);
    // The warp uses 1.7 m whatever the cameras' heights (1.5 and 1.7 in this batch): the
    // camera's own height changes the first sample's features only.
    let own = RefineInput::new(
        &cfg.clone().with_fixed_camera_height(None),
        &out.objects,
        &maps,
        &input,
    );
    // (The second camera's 1.7 m is a float32 in the input: within rounding.)
    let gap = |s: usize| {
        let (a, b) = (
            own.features.clone().narrow(0, s, 1),
            refine_in.features.clone().narrow(0, s, 1),
        );
        (a - b).abs().max().into_scalar::<f32>()
    };
    assert!(
        gap(0) > 1e-3,
        "the first sample's own height moves its features: {}",
        gap(0)
    );
    assert!(
        gap(1) < 1e-5,
        "the second sample's height is 1.7 m: {}",
        gap(1)
    );
    let refine_net = cfg.init(&dev);
    let probs = refine_net.probabilities(refine_in.clone());
    assert_eq!(probs.dims(), [2, 7, 196, 200]);
    let probs: Vec<f32> = probs.into_data().try_to_vec::<f32>().expect("f32");
    let plane = 196 * 200;
    // min_score 0 renders every box: both samples are refined (not one-hot).
    for s in 0..2 {
        let bg = &probs[(s * 7 + 6) * plane..(s * 7 + 7) * plane];
        assert!(bg.iter().any(|&p| p < 0.999), "sample {s} refined");
    }
    // With no box in the second sample, its map is the background.
    let boxes = refine_in.boxes.clone();
    let mask: Vec<f32> = (0..2 * 7 * 49 * 50)
        .map(|i| if i < 7 * 49 * 50 { 1.0 } else { 0.0 })
        .collect();
    let mask = Tensor::<4>::from_data(TensorData::new(mask, [2, 7, 49, 50]), &dev);
    let one_empty = RefineInput {
        boxes: boxes * mask,
        ..refine_in
    };
    let probs: Vec<f32> = refine_net
        .probabilities(one_empty)
        .into_data()
        .try_to_vec()
        .expect("f32");
    let second = &probs[7 * plane..];
    for c in 0..7 {
        let want = if c == 6 { 1.0 } else { 0.0 };
        assert!(
            second[c * plane..(c + 1) * plane]
                .iter()
                .all(|&p| p == want),
            "class {c}"
        );
    }
    assert!(
        probs[6 * plane..7 * plane].iter().any(|&p| p < 0.999),
        "the first still refined"
    );
}

/// A refine.json written before the reference's inputs existed reads as ours.
#[test]
fn older_refine_configs_read_as_ours() {
    let dev = Device::flex();
    let cfg = RefineConfig::tiny();
    let dir = tempfile::tempdir().expect("temp dir");
    refine::save(dir.path(), &cfg.init(&dev), &cfg).expect("save");
    let path = dir.path().join(refine::CONFIG_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("JSON");
    let obj = v.as_object_mut().expect("object");
    assert!(obj.remove("inputs").is_some() && obj.remove("fixed_camera_height").is_some());
    std::fs::write(&path, v.to_string()).expect("write");
    let (_, back) = refine::load(dir.path(), &dev).expect("an older config loads");
    assert_eq!(back.inputs, refine::RefineInputs::Bevgraph);
    assert_eq!(back.fixed_camera_height, None);
    // A setting no field reads is refused by name, not left at its default.
    v["box_shortcutt"] = false.into();
    std::fs::write(&path, v.to_string()).expect("write");
    let err = refine::load(dir.path(), &dev)
        .expect_err("unknown setting")
        .to_string();
    assert!(
        err.contains("refine.json") && err.contains("does not know: box_shortcutt"),
        "{err}"
    );
}
