//! The synthetic world: a local road map (map lanes with successor links, as real maps store
//! them), what is painted and built on it, the objects standing on it, and the camera rig
//! that looks at it.
//!
//! # Frames
//! - **World**: metres on a flat ground plane, `x` east, `y` north, `z` up; the ground is
//!   `z = 0`.
//! - **Ego**: the car's position `(x, y)` on the ground and its heading (radians from +x
//!   towards +y).
//! - **Camera** (docs/protocol.md §1): `x` right, `y` down, `z` forward. The camera sits `height`
//!   metres above the ground at the ego position, looks along the ego heading, tilted by `pitch`
//!   (positive: looking down) and rolled by `roll` (positive: clockwise as seen from behind).
//!
//! The generator ([`crate::worldgen`]) builds worlds, the renderer ([`crate::render`]) draws
//! them and the `dataset` crate's `groundtruth` extracts the labels; all three share these types.

use geom::{Pinhole, Point};

/// Which way a map lane turns at an intersection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Turn {
    /// Straight through.
    Straight,
    /// A left turn.
    Left,
    /// A right turn.
    Right,
}

/// What a map lane is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaneKind {
    /// A lane of a road segment.
    Road,
    /// A lane connector inside an intersection.
    Connector(Turn),
}

/// One map lane: its centerline, densely sampled, in the direction of travel.
#[derive(Clone, Debug, PartialEq)]
pub struct MapLane {
    /// Index in [`World::lanes`].
    pub id: usize,
    /// Centerline polyline in world metres, start (entry) first, points at most 0.5 m apart.
    pub centerline: Vec<Point>,
    /// Lane width (metres).
    pub width: f64,
    /// Lanes that continue this one (indices into [`World::lanes`]): their first point is
    /// this lane's last point.
    pub successors: Vec<usize>,
    /// Road lane or intersection connector.
    pub kind: LaneKind,
}

/// How a line on the road is painted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MarkingStyle {
    /// Dashed white line between lanes of the same direction.
    Dashed,
    /// Solid line (road edge, or between opposite directions).
    Solid,
    /// Double solid line between opposite directions.
    DoubleSolid,
    /// A stop line across the lanes before an intersection.
    StopLine,
    /// A zebra crosswalk; the polyline is its centre line, across the road.
    Crosswalk,
}

/// A painted line (or crosswalk) on the ground.
#[derive(Clone, Debug, PartialEq)]
pub struct Marking {
    /// Polyline in world metres.
    pub polyline: Vec<Point>,
    /// Paint style.
    pub style: MarkingStyle,
    /// Paint width (metres): about 0.12–0.15 for lines, 0.4 for stop lines, the crosswalk's
    /// length along the road for crosswalks.
    pub width: f64,
    /// Whether the paint is yellow (opposite-direction separators in some regions).
    pub yellow: bool,
}

/// What covers a patch of ground.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SurfaceKind {
    /// Drivable asphalt (roads and intersections).
    Asphalt,
    /// Raised sidewalk (concrete).
    Sidewalk,
    /// Grass or verge.
    Grass,
}

/// A polygon of ground surface. Later polygons are drawn over earlier ones; ground not
/// covered by any polygon is [`World::background`].
#[derive(Clone, Debug, PartialEq)]
pub struct Surface {
    /// Simple polygon in world metres (either orientation).
    pub polygon: Vec<Point>,
    /// Surface type.
    pub kind: SurfaceKind,
}

/// A simple building: a box standing on the ground.
#[derive(Clone, Debug, PartialEq)]
pub struct Building {
    /// Footprint polygon (convex, world metres).
    pub footprint: Vec<Point>,
    /// Height (metres).
    pub height: f64,
    /// Wall colour, sRGB.
    pub color: [u8; 3],
}

/// A traffic object standing on the ground: a box.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldObject {
    /// Class name, one of the paper's six (car, truck, bus, pedestrian, motorcycle, bicycle).
    pub class: String,
    /// Centre of the footprint, world metres.
    pub center: Point,
    /// Length (metres) along `heading`.
    pub length: f64,
    /// Width (metres).
    pub width: f64,
    /// Height (metres).
    pub height: f64,
    /// Direction of the length axis, radians from +x towards +y (any value).
    pub heading: f64,
    /// Body colour, sRGB.
    pub color: [u8; 3],
}

impl WorldObject {
    /// The four footprint corners in world metres, counter-clockwise.
    pub fn footprint(&self) -> [Point; 4] {
        let (s, c) = self.heading.sin_cos();
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        let d = [c, s];
        let n = [-s, c];
        let at = |a: f64, b: f64| {
            [
                self.center[0] + a * d[0] + b * n[0],
                self.center[1] + a * d[1] + b * n[1],
            ]
        };
        [at(hl, hw), at(-hl, hw), at(-hl, -hw), at(hl, -hw)]
    }
}

/// A local road map with everything on it.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// Map lanes with successor links.
    pub lanes: Vec<MapLane>,
    /// Painted lines, stop lines, crosswalks.
    pub markings: Vec<Marking>,
    /// Ground surfaces, drawn in order.
    pub surfaces: Vec<Surface>,
    /// Ground not covered by a surface.
    pub background: SurfaceKind,
    /// Buildings.
    pub buildings: Vec<Building>,
    /// Traffic objects.
    pub objects: Vec<WorldObject>,
    /// Left-hand traffic (as in Singapore): vehicles keep left.
    pub left_hand_traffic: bool,
    /// Number of intersections in the map (for statistics).
    pub intersections: usize,
}

/// The camera on the ego car.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraRig {
    /// Intrinsics and image size.
    pub intrinsics: Pinhole,
    /// Ego (camera) position on the ground, world metres.
    pub position: Point,
    /// Ego heading, radians from +x towards +y.
    pub heading: f64,
    /// Camera height above the ground (metres).
    pub height: f64,
    /// Pitch (radians, positive looks down).
    pub pitch: f64,
    /// Roll (radians).
    pub roll: f64,
}

impl CameraRig {
    /// The rotation world -> camera as a row-major 3 x 3 matrix (camera axes expressed in
    /// world coordinates, one per row: right, down, forward).
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        let (sh, ch) = self.heading.sin_cos();
        // Level camera: forward = heading direction, right = forward rotated clockwise,
        // down = -z.
        let f0 = [ch, sh, 0.0];
        let r0 = [sh, -ch, 0.0];
        let d0 = [0.0, 0.0, -1.0];
        // Pitch about the right axis (looking down tilts forward towards down).
        let (sp, cp) = self.pitch.sin_cos();
        let f1 = add(scale(f0, cp), scale(d0, sp));
        let d1 = add(scale(d0, cp), scale(f0, -sp));
        // Roll about the forward axis.
        let (sr, cr) = self.roll.sin_cos();
        let r2 = add(scale(r0, cr), scale(d1, sr));
        let d2 = add(scale(d1, cr), scale(r0, -sr));
        [r2, d2, f1]
    }

    /// A world point `(x, y, z)` in the camera frame.
    pub fn world_to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotation();
        let d = [
            p[0] - self.position[0],
            p[1] - self.position[1],
            p[2] - self.height,
        ];
        [dot(r[0], d), dot(r[1], d), dot(r[2], d)]
    }

    /// A camera-frame point in the world.
    pub fn camera_to_world(&self, c: [f64; 3]) -> [f64; 3] {
        let r = self.rotation();
        let w = add(add(scale(r[0], c[0]), scale(r[1], c[1])), scale(r[2], c[2]));
        [
            w[0] + self.position[0],
            w[1] + self.position[1],
            w[2] + self.height,
        ]
    }

    /// A ground point of the world in the camera's BEV plane `(x, z)` (docs/protocol.md §1: the
    /// camera's x–z plane; the camera height is ignored, as the reference code does for labels).
    pub fn ground_to_bev(&self, p: Point) -> Point {
        let c = self.world_to_camera([p[0], p[1], 0.0]);
        [c[0], c[2]]
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig(pitch: f64, roll: f64) -> CameraRig {
        CameraRig {
            intrinsics: Pinhole {
                fx: 633.0,
                fy: 633.0,
                cx: 400.0,
                cy: 224.0,
                width: 800,
                height: 448,
            },
            position: [10.0, 5.0],
            heading: 0.7,
            height: 1.6,
            pitch,
            roll,
        }
    }

    #[test]
    fn level_camera_axes() {
        let r = rig(0.0, 0.0);
        // 10 m ahead on the ground: forward 10, down 1.6 (the ground is below), right 0.
        let ahead = [10.0 + 10.0 * 0.7f64.cos(), 5.0 + 10.0 * 0.7f64.sin(), 0.0];
        let c = r.world_to_camera(ahead);
        assert!(
            (c[0]).abs() < 1e-12 && (c[1] - 1.6).abs() < 1e-12 && (c[2] - 10.0).abs() < 1e-12,
            "{c:?}"
        );
        // A point to the right of the car (heading rotated clockwise) has positive x.
        let right = [10.0 + 0.7f64.sin(), 5.0 - 0.7f64.cos(), 1.6];
        let c = r.world_to_camera(right);
        assert!(
            (c[0] - 1.0).abs() < 1e-12 && c[1].abs() < 1e-12 && c[2].abs() < 1e-12,
            "{c:?}"
        );
    }

    #[test]
    fn pitch_down_moves_ground_points_up_in_the_image_frame() {
        let level = rig(0.0, 0.0).world_to_camera([20.0, 12.0, 0.0]);
        let down = rig(0.05, 0.0).world_to_camera([20.0, 12.0, 0.0]);
        // Looking down, a ground point ahead appears less far below the optical axis.
        assert!(down[1] / down[2] < level[1] / level[2]);
    }

    #[test]
    fn camera_round_trip_and_rotation_is_orthonormal() {
        let r = rig(0.03, -0.02);
        let m = r.rotation();
        for i in 0..3 {
            for j in 0..3 {
                let d = dot(m[i], m[j]);
                assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let p = [3.0, -7.0, 2.5];
        let back = r.camera_to_world(r.world_to_camera(p));
        for k in 0..3 {
            assert!((back[k] - p[k]).abs() < 1e-9);
        }
    }

    #[test]
    fn footprint_is_counter_clockwise_with_the_right_size() {
        let o = WorldObject {
            class: "car".into(),
            center: [1.0, 2.0],
            length: 4.0,
            width: 2.0,
            height: 1.5,
            heading: 0.3,
            color: [200, 0, 0],
        };
        let f = o.footprint();
        assert!((geom::signed_area(&f) - 8.0).abs() < 1e-12);
    }
}
