//! Small hand-built worlds and a camera rig, for the renderer's tests, examples and
//! benchmark (independent of the world generator): a straight road with two lanes each way,
//! and a four-way intersection of two such roads.

use geom::{Pinhole, Point, Rng};

use crate::world::{
    Building, CameraRig, LaneKind, MapLane, Marking, MarkingStyle, Surface, SurfaceKind, Turn,
    World, WorldObject,
};

/// Lane width of the fixtures (metres).
pub const LANE_WIDTH: f64 = 3.5;
/// Half the width of the asphalt of a 2 + 2 lane road (metres).
const HALF_ROAD: f64 = 7.0;
/// Sidewalk width (metres).
const SIDEWALK: f64 = 4.0;

/// A nuScenes-like front camera scaled to `width x height` (f = 633 px at 800 px wide,
/// principal point at the centre), 1.6 m above the ground at the origin, looking along +x,
/// pitched down by 0.01 rad. Move it by setting `position` / `heading`.
pub fn rig(width: u32, height: u32) -> CameraRig {
    let f = 633.0 * f64::from(width) / 800.0;
    CameraRig {
        intrinsics: Pinhole {
            fx: f,
            fy: f,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            width,
            height,
        },
        position: [0.0, 0.0],
        heading: 0.0,
        height: 1.6,
        pitch: 0.01,
        roll: 0.0,
    }
}

/// A world with nothing in it but `background` ground (for tests).
pub fn empty(background: SurfaceKind) -> World {
    World {
        lanes: vec![],
        markings: vec![],
        surfaces: vec![],
        background,
        buildings: vec![],
        objects: vec![],
        left_hand_traffic: false,
        intersections: 0,
    }
}

/// Points from `a` to `b` at most 0.5 m apart, both ends included.
pub fn polyline(a: Point, b: Point) -> Vec<Point> {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = ((len / 0.5).ceil() as usize).max(1);
    (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
        })
        .collect()
}

/// An axis-aligned rectangle, counter-clockwise.
pub fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Point> {
    vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
}

/// An object of one of the six classes with a typical size.
pub fn object(class: &str, center: Point, heading: f64, color: [u8; 3]) -> WorldObject {
    let (length, width, height) = match class {
        "car" => (4.6, 1.9, 1.6),
        "truck" => (8.5, 2.5, 3.4),
        "bus" => (11.5, 2.9, 3.3),
        "pedestrian" => (0.7, 0.65, 1.75),
        "bicycle" => (1.8, 0.6, 1.7),
        "motorcycle" => (2.1, 0.8, 1.5),
        _ => (1.0, 1.0, 1.0),
    };
    WorldObject {
        class: class.to_string(),
        center,
        length,
        width,
        height,
        heading,
        color,
    }
}

fn marking(a: Point, b: Point, style: MarkingStyle, width: f64, yellow: bool) -> Marking {
    Marking {
        polyline: polyline(a, b),
        style,
        width,
        yellow,
    }
}

fn lane(id: usize, a: Point, b: Point, kind: LaneKind) -> MapLane {
    MapLane {
        id,
        centerline: polyline(a, b),
        width: LANE_WIDTH,
        successors: vec![],
        kind,
    }
}

/// A row of buildings along `[x0, x1]` (local frame: along the road), set back between
/// `y0` and `y0 + depth` on one side (`side` +1 left, -1 right), mapped to the world by
/// `to_world`.
fn building_row(
    rng: &mut Rng,
    x0: f64,
    x1: f64,
    y0: f64,
    side: f64,
    to_world: &dyn Fn(Point) -> Point,
    out: &mut Vec<Building>,
) {
    const PALETTE: [[u8; 3]; 8] = [
        [178, 160, 140],
        [150, 150, 155],
        [190, 180, 165],
        [140, 100, 85],
        [205, 200, 190],
        [120, 125, 135],
        [170, 130, 100],
        [215, 210, 200],
    ];
    let mut x = x0 + rng.range(0.0, 4.0);
    while x < x1 {
        let len = rng.range(10.0, 26.0).min(x1 - x);
        if len < 5.0 {
            break;
        }
        let depth = rng.range(8.0, 18.0);
        let inset = rng.range(0.0, 2.5);
        let (ya, yb) = (side * (y0 + inset), side * (y0 + inset + depth));
        let fp = rect(x, ya.min(yb), x + len, ya.max(yb));
        out.push(Building {
            footprint: fp.into_iter().map(to_world).collect(),
            height: rng.range(5.0, 24.0),
            color: PALETTE[rng.int(0, PALETTE.len() - 1)],
        });
        x += len + rng.range(1.5, 7.0);
    }
}

/// A straight east-west road (along +x, from x = -60 to 400 m) with two lanes each way,
/// right-hand traffic: a double solid yellow centre line, dashed lane lines, solid edges,
/// sidewalks, grass beyond, rows of buildings and a dozen objects of every class. The rig
/// of [`rig`] placed at `[0, -1.75]` drives in the inner eastbound lane.
pub fn straight_road() -> World {
    let (x0, x1) = (-60.0, 400.0);
    let e = HALF_ROAD;
    let surfaces = vec![
        Surface {
            polygon: rect(x0, -e, x1, e),
            kind: SurfaceKind::Asphalt,
        },
        Surface {
            polygon: rect(x0, e, x1, e + SIDEWALK),
            kind: SurfaceKind::Sidewalk,
        },
        Surface {
            polygon: rect(x0, -e - SIDEWALK, x1, -e),
            kind: SurfaceKind::Sidewalk,
        },
    ];
    let markings = vec![
        marking([x0, 0.0], [x1, 0.0], MarkingStyle::DoubleSolid, 0.12, true),
        marking(
            [x0, LANE_WIDTH],
            [x1, LANE_WIDTH],
            MarkingStyle::Dashed,
            0.12,
            false,
        ),
        marking(
            [x0, -LANE_WIDTH],
            [x1, -LANE_WIDTH],
            MarkingStyle::Dashed,
            0.12,
            false,
        ),
        marking(
            [x0, e - 0.3],
            [x1, e - 0.3],
            MarkingStyle::Solid,
            0.15,
            false,
        ),
        marking(
            [x0, -e + 0.3],
            [x1, -e + 0.3],
            MarkingStyle::Solid,
            0.15,
            false,
        ),
    ];
    let half = LANE_WIDTH / 2.0;
    let lanes = vec![
        lane(0, [x0, -half], [x1, -half], LaneKind::Road),
        lane(1, [x0, -3.0 * half], [x1, -3.0 * half], LaneKind::Road),
        lane(2, [x1, half], [x0, half], LaneKind::Road),
        lane(3, [x1, 3.0 * half], [x0, 3.0 * half], LaneKind::Road),
    ];
    let mut rng = Rng::new(11);
    let mut buildings = Vec::new();
    let id = |p: Point| p;
    building_row(
        &mut rng,
        -30.0,
        380.0,
        e + SIDEWALK + 2.0,
        1.0,
        &id,
        &mut buildings,
    );
    building_row(
        &mut rng,
        -30.0,
        380.0,
        e + SIDEWALK + 2.0,
        -1.0,
        &id,
        &mut buildings,
    );
    let pi = std::f64::consts::PI;
    let objects = vec![
        object("car", [14.0, -half + 0.1], 0.0, [180, 25, 30]),
        object("car", [27.0, -3.0 * half], 0.02, [230, 230, 235]),
        object("truck", [45.0, -3.0 * half], 0.0, [30, 70, 150]),
        object("car", [33.0, half], pi, [25, 25, 30]),
        object("bus", [62.0, 3.0 * half], pi, [230, 180, 30]),
        object("car", [80.0, -half], 0.0, [90, 110, 130]),
        object("motorcycle", [38.0, -half], 0.0, [200, 60, 20]),
        object("pedestrian", [11.0, e + 1.5], 0.5 * pi, [40, 90, 160]),
        object("pedestrian", [19.0, -e - 2.2], -0.3, [200, 60, 60]),
        object("pedestrian", [26.0, e + 2.8], pi, [60, 140, 70]),
        object("bicycle", [17.0, -e + 0.9], 0.0, [20, 120, 180]),
        object("car", [8.0, e + SIDEWALK + 0.8], 0.0, [120, 120, 125]),
    ];
    World {
        lanes,
        markings,
        surfaces,
        background: SurfaceKind::Grass,
        buildings,
        objects,
        left_hand_traffic: false,
        intersections: 0,
    }
}

/// A four-way intersection at the origin of two roads like [`straight_road`]'s (one along
/// x, one along y), right-hand traffic: stop lines before the intersection, zebra crosswalks
/// on every arm, L-shaped (concave) corner sidewalks, buildings on the four blocks, traffic
/// waiting and crossing. The rig of [`intersection_rig`] approaches from the west.
pub fn intersection() -> World {
    let e = HALF_ROAD;
    let far = 200.0;
    let s = e + SIDEWALK;
    let mut surfaces = vec![
        Surface {
            polygon: rect(-far, -e, far, e),
            kind: SurfaceKind::Asphalt,
        },
        Surface {
            polygon: rect(-e, -far, e, far),
            kind: SurfaceKind::Asphalt,
        },
    ];
    for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
        let l = [[e, e], [far, e], [far, s], [s, s], [s, far], [e, far]];
        surfaces.push(Surface {
            polygon: l.iter().map(|p| [sx * p[0], sy * p[1]]).collect(),
            kind: SurfaceKind::Sidewalk,
        });
    }
    // Arms in a local frame (u outwards from the centre, v to the left of u), rotated by
    // the arm's angle. Traffic towards the centre drives at v > 0 (right-hand traffic).
    let mut markings = Vec::new();
    let mut lanes = Vec::new();
    let half = LANE_WIDTH / 2.0;
    let start = 13.0;
    for arm in 0..4 {
        let ang = f64::from(arm) * std::f64::consts::FRAC_PI_2;
        let (sn, cs) = ang.sin_cos();
        let w = |u: f64, v: f64| [u * cs - v * sn, u * sn + v * cs];
        markings.push(marking(
            w(start, 0.0),
            w(far, 0.0),
            MarkingStyle::DoubleSolid,
            0.12,
            true,
        ));
        for v in [LANE_WIDTH, -LANE_WIDTH] {
            markings.push(marking(
                w(start, v),
                w(far, v),
                MarkingStyle::Dashed,
                0.12,
                false,
            ));
        }
        for v in [e - 0.3, -e + 0.3] {
            markings.push(marking(
                w(start, v),
                w(far, v),
                MarkingStyle::Solid,
                0.15,
                false,
            ));
        }
        markings.push(marking(
            w(12.0, 0.1),
            w(12.0, e - 0.1),
            MarkingStyle::StopLine,
            0.4,
            false,
        ));
        markings.push(marking(
            w(9.5, -e + 0.2),
            w(9.5, e - 0.2),
            MarkingStyle::Crosswalk,
            3.0,
            false,
        ));
        // Incoming lanes (towards the centre) and outgoing lanes.
        for v in [half, 3.0 * half] {
            let id = lanes.len();
            lanes.push(lane(id, w(far, v), w(e, v), LaneKind::Road));
        }
        for v in [-half, -3.0 * half] {
            let id = lanes.len();
            lanes.push(lane(id, w(e, v), w(far, v), LaneKind::Road));
        }
    }
    // Straight connectors: arm k's incoming lane i continues into arm (k + 2)'s outgoing
    // lane i.
    for arm in 0..4usize {
        let opposite = (arm + 2) % 4;
        for i in 0..2 {
            let incoming = 4 * arm + i;
            let outgoing = 4 * opposite + 2 + i;
            let a = *lanes[incoming].centerline.last().unwrap_or(&[0.0, 0.0]);
            let b = lanes[outgoing].centerline[0];
            let id = lanes.len();
            let mut c = lane(id, a, b, LaneKind::Connector(Turn::Straight));
            c.successors = vec![outgoing];
            lanes.push(c);
            lanes[incoming].successors.push(id);
        }
    }
    let mut rng = Rng::new(12);
    let mut buildings = Vec::new();
    for arm in 0..4 {
        let ang = f64::from(arm) * std::f64::consts::FRAC_PI_2;
        let (sn, cs) = ang.sin_cos();
        let to_world = move |p: Point| [p[0] * cs - p[1] * sn, p[0] * sn + p[1] * cs];
        building_row(
            &mut rng,
            s + 3.0,
            150.0,
            s + 2.0,
            1.0,
            &to_world,
            &mut buildings,
        );
    }
    let pi = std::f64::consts::PI;
    let objects = vec![
        object("car", [-19.0, -half], 0.0, [40, 60, 120]),
        object("car", [18.5, half], pi, [200, 200, 205]),
        object("car", [26.0, 3.0 * half], pi, [150, 20, 20]),
        object("car", [half, 1.0], 0.5 * pi, [60, 60, 60]),
        object("truck", [3.0 * half, -24.0], 0.5 * pi, [220, 220, 215]),
        object("bus", [-half, 30.0], -0.5 * pi, [200, 40, 40]),
        object("pedestrian", [9.5, -2.5], 0.5 * pi, [150, 40, 120]),
        object("pedestrian", [9.3, 3.0], -0.5 * pi, [30, 30, 35]),
        object("pedestrian", [-9.2, 9.0], 0.0, [220, 200, 40]),
        object("pedestrian", [12.0, -9.5], 0.0, [50, 120, 60]),
        object("bicycle", [-2.0, 16.0], -0.5 * pi, [200, 200, 30]),
        object("motorcycle", [-25.0, -3.0 * half], 0.0, [150, 20, 25]),
    ];
    World {
        lanes,
        markings,
        surfaces,
        background: SurfaceKind::Grass,
        buildings,
        objects,
        left_hand_traffic: false,
        intersections: 1,
    }
}

/// The rig of [`rig`] in the intersection world: 32 m west of the centre in the inner
/// eastbound lane, looking east.
pub fn intersection_rig(width: u32, height: u32) -> CameraRig {
    CameraRig {
        position: [-32.0, -LANE_WIDTH / 2.0],
        ..rig(width, height)
    }
}

/// The rig of [`rig`] on the straight road, in the inner eastbound lane.
pub fn straight_road_rig(width: u32, height: u32) -> CameraRig {
    CameraRig {
        position: [0.0, -LANE_WIDTH / 2.0],
        ..rig(width, height)
    }
}
