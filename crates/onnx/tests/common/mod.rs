//! Shared helpers: networks with non-trivial batch norms, inputs, and the ORT switch.

#![allow(dead_code)]

use std::path::PathBuf;

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;
use model::{SampleCamera, Stsu, StsuConfig, StsuInput, StsuOutput};

/// Gives every batch norm random statistics and affine parameters (a freshly initialised
/// one is the identity, which would hide a wrong folding).
struct RandomBatchNorms {
    path: Vec<String>,
}

impl ModuleMapper for RandomBatchNorms {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = self.path.last().cloned().unwrap_or_default();
        let range = match name.as_str() {
            "running_var" => Some((0.3, 2.0)),
            "running_mean" => Some((-0.3, 0.3)),
            // Batch and layer norms alike.
            "gamma" => Some((0.5, 1.5)),
            "beta" => Some((-0.3, 0.3)),
            _ => None,
        };
        match range {
            Some((lo, hi)) => param.map(|t| {
                let shape = t.shape();
                Tensor::random(shape, Distribution::Uniform(lo, hi), &t.device())
            }),
            None => param,
        }
    }
}

/// The device's random generator is one for the process: a test's seeding and drawing must
/// not interleave with another test's (the tests of this binary run in parallel), or its
/// weights and inputs depend on the other tests' timing.
static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `f` (which draws from the device's generator) run while no other test draws.
pub fn locked<T>(f: impl FnOnce() -> T) -> T {
    let _turn = RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    f()
}

/// `f` run right after seeding `device` with `seed`, no other test drawing in between.
fn seeded<T>(device: &Device, seed: u64, f: impl FnOnce() -> T) -> T {
    let _turn = RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    device.seed(seed);
    f()
}

/// `cfg`'s network, seeded, with random batch-norm statistics, in inference mode.
pub fn network(cfg: &StsuConfig, device: &Device, seed: u64) -> Stsu {
    seeded(device, seed, || {
        let net = cfg.init(device);
        net.map(&mut RandomBatchNorms { path: Vec::new() }).valid()
    })
}

/// Two cameras that differ (intrinsics, height), given at 1600 x 900.
pub fn camera(i: usize, left_hand_traffic: bool) -> SampleCamera {
    SampleCamera {
        camera: geom::Pinhole {
            fx: 1266.4 - 100.0 * i as f64,
            fy: 1266.4 - 90.0 * i as f64,
            cx: 816.3 + 20.0 * i as f64,
            cy: 491.5 - 30.0 * i as f64,
            width: 1600,
            height: 900,
        },
        height: 1.51 + 0.2 * i as f64,
        left_hand_traffic,
    }
}

/// A seeded random batch at `size`; sample `i` is left-hand iff `left[i]`.
pub fn input(size: [usize; 2], left: &[bool], device: &Device, seed: u64) -> StsuInput {
    let [h, w] = size;
    let images = seeded(device, seed, || {
        Tensor::<4>::random(
            [left.len(), 3, h, w],
            Distribution::Uniform(0.0, 1.0),
            device,
        )
    });
    let cams: Vec<SampleCamera> = left
        .iter()
        .enumerate()
        .map(|(i, &l)| camera(i, l))
        .collect();
    StsuInput::new(images, &cams)
}

/// The ONNX Runtime library, or `None` after [`testkit::skip`] (a failure when
/// `BEVGRAPH_REQUIRE_ORT=1`, as in CI): when the `ort` feature (on by default) is off, or
/// when no libonnxruntime is found.
pub fn ort_library(test: &str) -> Option<PathBuf> {
    #[cfg(feature = "ort")]
    {
        if let Some(p) = onnx::default_library_path() {
            return Some(p);
        }
        let why = "no libonnxruntime (run scripts/fetch-onnxruntime.sh)";
        testkit::skip(test, testkit::Tool::Ort, why);
        None
    }
    #[cfg(not(feature = "ort"))]
    {
        testkit::skip(test, testkit::Tool::Ort, "the `ort` feature is off");
        None
    }
}

/// A tensor as host data.
pub fn host<const D: usize>(t: Tensor<D>) -> (Vec<usize>, Vec<f32>) {
    let shape = t.dims().to_vec();
    let data = t
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data");
    (shape, data)
}

/// The largest absolute difference of two equally shaped arrays.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The outputs as host arrays, in `onnx::OUTPUTS` order.
pub fn outputs(o: StsuOutput) -> Vec<(Vec<usize>, Vec<f32>)> {
    let mut v = vec![
        host(o.lanes.logits),
        host(o.lanes.control),
        host(o.lanes.assoc_features),
        host(o.lanes.assoc_logits),
        host(o.objects.logits),
        host(o.objects.boxes),
    ];
    v.extend(o.lanes.endpoints.map(host));
    v
}
