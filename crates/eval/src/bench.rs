//! Generated scene pairs for the evaluation benchmark and for tests: seeded, with 10–40 GT
//! centerlines per sample (successor chains and forks), predictions that jitter, drop,
//! duplicate and invent lanes, association matrices with errors, and objects.

use scene::{Centerline, LaneGraph, Object, Scene};

pub use geom::Rng;

/// Settings of the generated pairs.
#[derive(Clone, Debug, PartialEq)]
pub struct PairSettings {
    /// GT centerlines per sample, inclusive range.
    pub lanes: (usize, usize),
    /// GT objects per sample, inclusive range.
    pub objects: (usize, usize),
    /// Fraction of samples with no GT centerline at all.
    pub empty_fraction: f64,
}

impl Default for PairSettings {
    fn default() -> Self {
        PairSettings {
            lanes: (10, 40),
            objects: (0, 12),
            empty_fraction: 0.02,
        }
    }
}

const CLASSES: [&str; 6] = ["car", "truck", "bus", "pedestrian", "motorcycle", "bicycle"];

fn clamp_point(p: [f64; 2]) -> [f64; 2] {
    [p[0].clamp(-25.0, 25.0), p[1].clamp(1.0, 50.0)]
}

fn random_lane(rng: &mut Rng, start: Option<[f64; 2]>) -> Vec<[f64; 2]> {
    let p0 = start.unwrap_or_else(|| [rng.range(-24.0, 24.0), rng.range(1.0, 45.0)]);
    let heading = rng.range(0.2, std::f64::consts::PI - 0.2)
        + if rng.uniform() < 0.15 {
            std::f64::consts::PI
        } else {
            0.0
        };
    let len = rng.range(6.0, 30.0);
    let bend = rng.range(-0.6, 0.6);
    let p2 = [p0[0] + len * heading.cos(), p0[1] + len * heading.sin()];
    let mid = [(p0[0] + p2[0]) / 2.0, (p0[1] + p2[1]) / 2.0];
    let p1 = [
        mid[0] - bend * len * heading.sin() / 2.0,
        mid[1] + bend * len * heading.cos() / 2.0,
    ];
    vec![clamp_point(p0), clamp_point(p1), clamp_point(p2)]
}

/// One GT scene and its prediction.
pub fn generate_pair(rng: &mut Rng, index: usize, s: &PairSettings) -> (Scene, Scene) {
    let token = format!("sample-{index:06}");
    let n_gt = if rng.uniform() < s.empty_fraction {
        0
    } else {
        rng.int(s.lanes.0, s.lanes.1)
    };
    let mut lanes: Vec<Vec<[f64; 2]>> = Vec::with_capacity(n_gt);
    let mut edges: Vec<[usize; 2]> = Vec::new();
    while lanes.len() < n_gt {
        // A successor of an existing lane (a chain or a fork) or a new lane.
        if !lanes.is_empty() && rng.uniform() < 0.6 {
            let from = rng.int(0, lanes.len() - 1);
            let end = lanes[from][2];
            lanes.push(random_lane(rng, Some(end)));
            edges.push([from, lanes.len() - 1]);
        } else {
            lanes.push(random_lane(rng, None));
        }
    }
    let objects: Vec<Object> = (0..rng.int(s.objects.0, s.objects.1))
        .map(|_| {
            let class = CLASSES[rng.int(0, CLASSES.len() - 1)];
            let (l, w) = match class {
                "car" => (4.6, 1.9),
                "truck" => (7.0, 2.5),
                "bus" => (11.0, 2.9),
                "pedestrian" => (0.7, 0.7),
                _ => (2.0, 0.8),
            };
            Object {
                class: class.to_string(),
                center: [rng.range(-22.0, 22.0), rng.range(3.0, 48.0)],
                length: l * rng.range(0.9, 1.1),
                width: w * rng.range(0.9, 1.1),
                yaw: rng.range(0.0, std::f64::consts::PI),
                score: None,
            }
        })
        .collect();
    let gt = Scene {
        token: token.clone(),
        lanes: LaneGraph {
            lanes: lanes
                .iter()
                .map(|p| Centerline {
                    points: p.clone(),
                    score: None,
                })
                .collect(),
            edges: edges.clone(),
            association: None,
        },
        objects: objects.clone(),
        visibility: None,
        semantic: None,
    };

    // Predictions: most GT lanes jittered, some dropped or duplicated, some invented.
    let mut pred_lanes: Vec<Centerline> = Vec::new();
    let mut source: Vec<Option<usize>> = Vec::new();
    let sigma = rng.range(0.2, 1.5);
    for (k, l) in lanes.iter().enumerate() {
        let copies = match rng.uniform() {
            u if u < 0.12 => 0,
            u if u < 0.2 => 2,
            _ => 1,
        };
        for _ in 0..copies {
            let pts = l
                .iter()
                .map(|p| clamp_point([p[0] + sigma * rng.normal(), p[1] + sigma * rng.normal()]))
                .collect();
            pred_lanes.push(Centerline {
                points: pts,
                score: Some(rng.range(0.25, 1.0)),
            });
            source.push(Some(k));
        }
    }
    for _ in 0..rng.int(0, 4) {
        pred_lanes.push(Centerline {
            points: random_lane(rng, None),
            score: Some(rng.range(0.0, 0.8)),
        });
        source.push(None);
    }
    let m = pred_lanes.len();
    let mut assoc = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..m {
            let true_edge = match (source[i], source[j]) {
                (Some(a), Some(b)) => edges.contains(&[a, b]),
                _ => false,
            };
            let p = if true_edge {
                rng.range(0.2, 1.0)
            } else if rng.uniform() < 0.03 {
                rng.range(0.3, 0.9)
            } else {
                rng.range(0.0, 0.2)
            };
            assoc[i * m + j] = p;
        }
    }
    let mut pred_objects = Vec::new();
    for o in &objects {
        if rng.uniform() < 0.2 {
            continue; // missed
        }
        pred_objects.push(Object {
            center: [
                o.center[0] + 0.5 * rng.normal(),
                o.center[1] + 0.5 * rng.normal(),
            ],
            yaw: (o.yaw + 0.1 * rng.normal()).rem_euclid(std::f64::consts::PI)
                % std::f64::consts::PI,
            score: Some(rng.range(0.2, 1.0)),
            ..o.clone()
        });
    }
    let pred = Scene {
        token,
        lanes: LaneGraph {
            lanes: pred_lanes,
            edges: Vec::new(),
            association: Some(assoc),
        },
        objects: pred_objects,
        visibility: None,
        semantic: None,
    };
    (gt, pred)
}

/// `n` pairs from a seed.
pub fn generate_pairs(seed: u64, n: usize, s: &PairSettings) -> (Vec<Scene>, Vec<Scene>) {
    let mut rng = Rng::new(seed);
    (0..n).map(|i| generate_pair(&mut rng, i, s)).unzip()
}
