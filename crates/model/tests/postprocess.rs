//! Post-processing: valid scenes, thresholds, the association matrix, unit conversions.

use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softmax};
use model::{LaneOutput, ObjectOutput, PostProcessConfig, StsuConfig, StsuOutput};
use scene::{ClassList, ReadOptions, Scene};

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32")
}

fn validate(scenes: &[Scene]) {
    let classes = ClassList::paper();
    for s in scenes {
        if let Err(e) = scene::validate(s, &ReadOptions::prediction(&classes)) {
            panic!("invalid scene {}: {e}", s.token);
        }
    }
}

#[test]
fn network_output_gives_valid_scenes_within_thresholds() {
    let dev = Device::flex();
    dev.seed(21);
    let cfg = StsuConfig::tiny();
    let net = cfg.init(&dev);
    let out = net.forward(crate::common::input(&cfg, &[false, true], &dev, 22));
    let (n, m) = (cfg.num_lane_queries, cfg.num_object_queries);
    let lane_p = host(softmax(out.lanes.logits.clone(), 2).narrow(2, 1, 1));
    let assoc = host(sigmoid(out.lanes.assoc_logits.clone()));
    let classes = cfg.class_list().expect("classes");

    for (emit, obj_emit) in [(0.0, 0.0), (0.05, 0.05), (0.4, 0.15), (1.0, 1.0)] {
        let pp_cfg = PostProcessConfig::new()
            .with_lane_emit_threshold(emit)
            .with_object_emit_threshold(obj_emit);
        let pp = model::PostProcess::new(pp_cfg, classes.clone()).expect("valid");
        let scenes = pp.forward(&out, &["a", "b"]);
        assert_eq!(scenes.len(), 2);
        validate(&scenes);
        for (s, scene) in scenes.iter().enumerate() {
            let kept: Vec<usize> = (0..n)
                .filter(|&q| f64::from(lane_p[s * n + q]) > emit)
                .collect();
            let k = kept.len();
            assert_eq!(scene.lanes.len(), k, "emit {emit}");
            let a = scene.lanes.association.as_ref().expect("association");
            assert_eq!(a.len(), k * k);
            for (i, &qi) in kept.iter().enumerate() {
                let score = scene.lanes.lanes[i].score.expect("score");
                assert!((score - f64::from(lane_p[s * n + qi])).abs() < 1e-6);
                assert_eq!(
                    scene.lanes.lanes[i].points.len(),
                    cfg.lane_head.num_control_points
                );
                for (j, &qj) in kept.iter().enumerate() {
                    assert!((a[i * k + j] - f64::from(assoc[(s * n + qi) * n + qj])).abs() < 1e-6);
                }
            }
            for &[i, j] in &scene.lanes.edges {
                assert!(i != j && a[i * k + j] > 0.4);
                assert!(
                    scene.lanes.lanes[i].score > Some(0.3)
                        && scene.lanes.lanes[j].score > Some(0.3)
                );
            }
            assert!(scene.objects.len() <= m);
            assert!(scene.objects.iter().all(|o| o.score >= Some(obj_emit)));
            if obj_emit == 0.0 {
                assert_eq!(scene.objects.len(), m);
            }
        }
        if emit == 0.0 {
            assert_eq!(scenes[0].lanes.len(), n);
        }
        if emit == 1.0 {
            assert!(
                scenes
                    .iter()
                    .all(|s| s.lanes.is_empty() && s.objects.is_empty())
            );
        }
    }
}

/// One sample, two lanes and two objects with hand-picked outputs.
fn hand_output(dev: &Device) -> StsuOutput {
    let lanes = LaneOutput {
        logits: Tensor::from_floats([[[0.0, 10.0], [10.0, 0.0]]], dev),
        endpoints: None,
        control: Tensor::from_floats(
            [[
                [[0.5, 0.5], [0.5, 0.25], [0.6, 0.0]],
                [[0.1, 0.9], [0.2, 0.8], [0.3, 0.7]],
            ]],
            dev,
        ),
        assoc_features: Tensor::zeros([1, 2, 4], dev),
        assoc_logits: Tensor::from_floats([[[0.0, 5.0], [-5.0, 0.0]]], dev),
    };
    let objects = ObjectOutput {
        // car, truck, bus, pedestrian, motorcycle, bicycle, no object
        logits: Tensor::from_floats(
            [[
                [0.0, 1.0, 6.0, 0.0, 0.0, 0.0, 2.0],
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0],
            ]],
            dev,
        ),
        boxes: Tensor::from_floats(
            [[
                [0.57, 0.7346939, 0.09, 0.038, 1.52],
                [0.5, 0.5, 0.1, 0.1, 0.0],
            ]],
            dev,
        ),
    };
    StsuOutput {
        lanes,
        objects,
        aux: Vec::new(),
    }
}

#[test]
fn hand_values_convert_to_metres() {
    let dev = Device::flex();
    let pp = StsuConfig::tiny().postprocess().expect("valid");
    let scenes = pp.forward(&hand_output(&dev), &["hand"]);
    validate(&scenes);
    let s = &scenes[0];
    assert_eq!(s.token, "hand");
    // Lane 1 has p = sigmoid(-10): not emitted; lane 0 is, in metres.
    assert_eq!(s.lanes.len(), 1);
    let pts = &s.lanes.lanes[0].points;
    let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 1e-5;
    assert!(
        close(pts[0], [0.0, 25.5]) && close(pts[1], [0.0, 37.75]) && close(pts[2], [5.0, 50.0])
    );
    assert!((s.lanes.lanes[0].score.expect("score") - 1.0 / (1.0 + (-10f64).exp())).abs() < 1e-6);
    // The association of the one emitted lane with itself: sigmoid(0); no self-edge.
    assert_eq!(s.lanes.association, Some(vec![0.5]));
    assert!(s.lanes.edges.is_empty());
    // Object 0 is a bus (the no-object logit is not a class); object 1's best real class
    // has probability e / (e + 5 + e^10) < 0.05: not emitted.
    assert_eq!(s.objects.len(), 1);
    let bus = &s.objects[0];
    assert_eq!(bus.class, "bus");
    let z: f64 = [0.0f64, 1.0, 6.0, 0.0, 0.0, 0.0, 2.0]
        .iter()
        .map(|v| v.exp())
        .sum();
    assert!((bus.score.expect("score") - 6f64.exp() / z).abs() < 1e-5);
    assert!(close(bus.center, [3.5, 14.0]), "{:?}", bus.center);
    assert!((bus.length - 4.5).abs() < 1e-5 && (bus.width - 1.9).abs() < 1e-5);
    assert!((bus.yaw - 1.52).abs() < 1e-6);
}

#[test]
fn edges_follow_the_thresholds() {
    let dev = Device::flex();
    let mut out = hand_output(&dev);
    out.lanes.logits = Tensor::from_floats([[[0.0, 10.0], [0.0, 10.0]]], &dev);
    let pp = StsuConfig::tiny().postprocess().expect("valid");
    let s = &pp.forward(&out, &["e"])[0];
    assert_eq!(s.lanes.len(), 2);
    // sigmoid(5) > 0.4 from 0 to 1; sigmoid(-5) < 0.4 back.
    assert_eq!(s.lanes.edges, vec![[0, 1]]);
    let a = s.lanes.association.as_ref().expect("association");
    assert!((a[1] - 1.0 / (1.0 + (-5f64).exp())).abs() < 1e-6 && a.len() == 4);
}

#[test]
fn bad_thresholds_are_refused() {
    let bad = PostProcessConfig::new().with_association_threshold(1.5);
    let err = model::PostProcess::new(bad, ClassList::paper()).expect_err("out of range");
    assert!(err.to_string().contains("association_threshold"));
}
