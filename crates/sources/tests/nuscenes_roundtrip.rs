//! End to end: synthetic worlds -> nuScenes files (`nuscenes::from_synthetic`) -> `NuScenesSource`
//! -> the same ground truth as `groundtruth::ground_truth` gives directly, within the
//! rasterisation tolerance; then the `prepare` driver on the export; then, when a Python
//! with nuscenes-devkit is given (`BEVGRAPH_PYTHON`), the official devkit loads the files.
//!
//! Why a tolerance at all: the direct ground truth samples our polylines at 0.25 m, the
//! nuScenes path discretises the fitted arcline paths at 0.25 m (within 2 cm of the
//! polylines). Points near a cell border may fall into the neighbouring cell, so a lane's
//! visible cells can differ by a few, and its Bezier fit (on the visible points) by a few
//! centimetres; a lane with about 10 visible cells may be kept by one path and dropped by
//! the other. Cameras go through exact arithmetic (quaternions and translations) and agree
//! to 1e-9. Objects differ by the one thing the two paths do differently on purpose: the
//! synthetic ground truth puts a ground point into the camera frame and keeps `(x, z)`,
//! the nuScenes path (the reference code's transform) treats map points as lying in the
//! camera's `y = 0` plane, ignoring the camera height. Under the rigs' pitch and roll
//! (at most 1.5° and 1°) a box centre 40 m ahead moves by up to about 8 cm. So the
//! nuScenes boxes are checked exactly (1e-6) against the world's boxes under that
//! reference transform, and against the direct ground truth for class, order, size and
//! heading (within 1 cm and 0.01 rad).

use std::path::Path;

use dataset::groundtruth::{fov_mask, ground_truth};
use geom::{Parametrisation, Roi};
use scene::{ClassList, Scene};
use sources::nuscenes::from_synthetic::{
    ExportOptions, ExportSummary, export_synthetic, sample_token,
};
use sources::nuscenes::{NuScenesOptions, NuScenesSource};
use sources::prepare::{PrepareOptions, PrepareSource, SampleOutcome, run_prepare};
use synth::render::RenderConfig;
use synth::worldgen::{WorldConfig, generate_world, sample_rng};

const SEED: u64 = 21;
const SAMPLES: usize = 8;
/// Control points of matched lanes agree within this (metres).
const LANE_TOLERANCE: f64 = 0.35;

fn options() -> ExportOptions {
    ExportOptions {
        samples: SAMPLES,
        seed: SEED,
        world: WorldConfig {
            image_width: 400,
            image_height: 224,
            ..WorldConfig::default()
        },
        render: RenderConfig::plain(),
        quality: 80,
        map_worlds: 2,
        threads: 2,
        ..ExportOptions::default()
    }
}

fn export(dir: &Path) -> ExportSummary {
    export_synthetic(dir, &options(), &|_, _| {}).expect("export")
}

/// The largest distance between corresponding control points.
fn curve_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// For each lane of `direct`, the index of the lane of `other` with the closest control
/// points, if within [`LANE_TOLERANCE`].
fn match_lanes(direct: &Scene, other: &Scene) -> Vec<Option<usize>> {
    direct
        .lanes
        .lanes
        .iter()
        .map(|l| {
            other
                .lanes
                .lanes
                .iter()
                .enumerate()
                .map(|(k, o)| (k, curve_distance(&l.points, &o.points)))
                .filter(|(_, d)| *d <= LANE_TOLERANCE)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(k, _)| k)
        })
        .collect()
}

#[test]
fn the_export_gives_the_synthetic_ground_truth_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("nusc");
    let summary = export(&root);
    assert_eq!(summary.samples, SAMPLES);
    assert!(summary.max_fit_error <= sources::nuscenes::from_synthetic::DEFAULT_TOLERANCE);
    let source = NuScenesSource::open(&root, Some("v1.0-synth"), NuScenesOptions::default())
        .expect("open the export");
    assert_eq!(source.sample_keys().len(), SAMPLES);

    let cfg = options().world;
    let (roi, classes) = (Roi::default(), ClassList::paper());
    let (mut lanes_direct, mut lanes_matched, mut lanes_nusc) = (0, 0, 0);
    let (mut edges_direct, mut edges_kept) = (0, 0);
    let mut worst_lane: f64 = 0.0;
    let mut objects = 0;
    let mut worst_object: f64 = 0.0;
    for i in 0..SAMPLES {
        let (world, rig) = generate_world(&mut sample_rng(SEED, i as u64), &cfg);
        let want = ground_truth(&world, &rig, &roi, &classes, Parametrisation::ChordLength);
        let SampleOutcome::Ready(got) = source.prepare(&sample_token(i)).expect("prepare") else {
            panic!("sample {i} skipped");
        };
        // The camera.
        let (c, w) = (got.camera, rig.intrinsics);
        assert_eq!((c.width, c.height), (w.width, w.height));
        for (a, b) in [
            (c.fx, w.fx),
            (c.fy, w.fy),
            (c.cx, w.cx),
            (c.cy, w.cy),
            (got.camera_height, rig.height),
            (got.pitch, rig.pitch),
            (got.roll, rig.roll),
        ] {
            assert!((a - b).abs() < 1e-9, "sample {i}: {a} vs {b}");
        }
        assert_eq!(got.left_hand_traffic, world.left_hand_traffic, "sample {i}");
        assert!(got.image.is_file());

        // Objects: the same boxes in the same order.
        let (go, wo) = (&got.scene.objects, &want.scene.objects);
        assert_eq!(go.len(), wo.len(), "sample {i}: objects");
        // The reference transform of this camera: map points in its y = 0 plane.
        let r = rig.rotation();
        let (m00, m01, m10, m11) = (r[0][0], r[2][0], r[0][1], r[2][1]);
        let det = m00 * m11 - m01 * m10;
        let reference = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - rig.position[0], p[1] - rig.position[1]);
            [(m11 * dx - m01 * dy) / det, (-m10 * dx + m00 * dy) / det]
        };
        for (a, b) in go.iter().zip(wo) {
            assert_eq!(a.class, b.class);
            worst_object =
                worst_object.max((a.center[0] - b.center[0]).hypot(a.center[1] - b.center[1]));
            let exact = world.objects.iter().any(|o| {
                let c = reference(o.center);
                o.class == a.class && (c[0] - a.center[0]).hypot(c[1] - a.center[1]) < 1e-6
            });
            assert!(
                exact,
                "sample {i}: {a:?} is no world object under the reference transform"
            );
            assert!(
                (a.length - b.length).abs() < 1e-2 && (a.width - b.width).abs() < 1e-2,
                "sample {i}: {a:?} vs {b:?}"
            );
            let dyaw = (a.yaw - b.yaw).rem_euclid(std::f64::consts::PI);
            assert!(
                dyaw.min(std::f64::consts::PI - dyaw) < 1e-2,
                "{a:?} vs {b:?}"
            );
        }
        objects += go.len();

        // Lanes: matched by their control points; edges through the matching.
        let m = match_lanes(&want.scene, &got.scene);
        lanes_direct += want.scene.lanes.lanes.len();
        lanes_nusc += got.scene.lanes.lanes.len();
        lanes_matched += m.iter().flatten().count();
        for (l, k) in want.scene.lanes.lanes.iter().zip(&m) {
            if let Some(k) = k {
                worst_lane =
                    worst_lane.max(curve_distance(&l.points, &got.scene.lanes.lanes[*k].points));
            }
        }
        for &[a, b] in &want.scene.lanes.edges {
            if let (Some(x), Some(y)) = (m[a], m[b]) {
                edges_direct += 1;
                if got.scene.lanes.edges.contains(&[x, y]) {
                    edges_kept += 1;
                }
            }
        }

        // Visibility: no lidar in the export, so the FOV mask.
        if let Some(v) = &got.visibility {
            assert_eq!(v, &fov_mask(&roi, &rig.intrinsics), "sample {i}");
        }
    }
    eprintln!(
        "lanes: direct {lanes_direct}, nuScenes {lanes_nusc}, matched {lanes_matched}, \
         worst control-point distance {worst_lane:.4} m; edges {edges_kept} of {edges_direct}; \
         objects {objects}, worst centre distance {worst_object:.4} m"
    );
    assert!(lanes_direct > 20 && objects > 5, "a meaningful test");
    // Every lane of the direct GT is found, nearly all within the tolerance.
    assert!(
        lanes_matched * 100 >= lanes_direct * 95,
        "{lanes_matched} of {lanes_direct} lanes matched"
    );
    assert!(lanes_nusc.abs_diff(lanes_direct) * 100 <= lanes_direct * 5);
    assert_eq!(edges_kept, edges_direct, "edges between matched lanes");
}

#[test]
fn prepare_runs_on_the_export() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("nusc");
    export(&root);
    let source = NuScenesSource::open(&root, None, NuScenesOptions::default()).expect("open");
    let out = tmp.path().join("ds");
    let opts = PrepareOptions {
        threads: 2,
        chunk_size: 3,
        ..PrepareOptions::default()
    };
    let s = run_prepare(&source, &out, &opts, &|_, _| {}).expect("prepare");
    assert_eq!(s.samples + s.skipped, SAMPLES);
    assert_eq!(s.samples, SAMPLES, "{:?}", s.skipped_by_reason);
    // Scene names are in neither PON list.
    assert_eq!(s.splits.unassigned, SAMPLES);
    let ds = dataset::Dataset::open(&out).expect("open the dataset");
    assert_eq!(ds.samples.len(), SAMPLES);
    assert!(s.lanes > 0 && s.edges > 0);
}

/// The official nuscenes-devkit loads the export (SKIPPED unless `BEVGRAPH_PYTHON` names a
/// Python with the `nuscenes` package; a failure with `BEVGRAPH_REQUIRE_DEVKIT=1`, as in CI).
#[test]
fn the_devkit_loads_the_export() {
    let Some(python) = testkit::python("the_devkit_loads_the_export", testkit::Tool::Devkit) else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("nusc");
    let summary = export(&root);
    let expect = tmp.path().join("export-summary.json");
    std::fs::write(&expect, serde_json::to_string(&summary).expect("json")).expect("write");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scripts/nuscenes_devkit_check.py"
    );
    let out = std::process::Command::new(&python)
        .arg(script)
        .arg("--dataroot")
        .arg(&root)
        .args(["--version", "v1.0-synth", "--expect"])
        .arg(&expect)
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{text}");
    assert!(out.status.success(), "the devkit check failed:\n{text}");
    assert!(text.contains("all checks passed"), "{text}");
}
