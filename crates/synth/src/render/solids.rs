//! Buildings and traffic objects as shaded boxes, rasterised with a z-buffer.
//!
//! Every object is a few boxes in its own frame (a car is a body, a cabin with windows and
//! four wheels; a pedestrian legs, torso and head), all inside its footprint and height.
//! Each box face is clipped to the near plane in the camera frame, projected, and filled
//! as a convex polygon; the depth of each pixel comes from the face's plane (exact), and
//! the pixel is written only where it is nearer than what the depth buffer holds.

use geom::{Pinhole, Point};

use super::ground::to_u8;
use super::index::{Shadow, periodic_coverage};
use super::look::Look;
use super::paint::unit_hash;
use crate::world::{Building, CameraRig, World, WorldObject};

/// Near plane (metres along the camera z axis).
pub(super) const NEAR: f64 = 0.1;

/// How a face is coloured beyond its flat colour.
#[derive(Clone, Debug)]
enum Finish {
    /// One colour.
    Flat,
    /// Dark glass between two heights (world z, metres) on the side faces.
    Glass { z0: f64, z1: f64 },
    /// A building wall with a grid of windows; `s` runs along the wall from `origin`.
    Windows {
        origin: Point,
        along: Point,
        grid: WindowGrid,
    },
}

/// The window pattern of a building (metres).
#[derive(Clone, Copy, Debug)]
struct WindowGrid {
    /// Storey height.
    floor: f64,
    /// Window height and the sill under it.
    height: f64,
    sill: f64,
    /// Window spacing along the wall and window width.
    spacing: f64,
    width: f64,
    /// Glass colour (before lighting).
    colour: [f32; 3],
}

impl WindowGrid {
    fn for_building(index: usize) -> WindowGrid {
        let h = |k: u64| unit_hash(0xB01D, index as u64 * 8 + k);
        let floor = 2.8 + 1.0 * h(0);
        let height = floor * (0.35 + 0.25 * h(1));
        let spacing = 2.2 + 2.0 * h(2);
        let tint = h(3) as f32;
        WindowGrid {
            floor,
            height,
            sill: 0.5 * (floor - height),
            spacing,
            width: spacing * (0.3 + 0.4 * h(4)),
            colour: mix(WINDOW, [70.0, 62.0, 50.0], tint * tint),
        }
    }
}

/// A planar convex polygon in the world with its outward normal and finish.
#[derive(Clone, Debug)]
struct Face {
    points: Vec<[f64; 3]>,
    normal: [f64; 3],
    colour: [f32; 3],
    finish: Finish,
}

/// A box in an object's frame: `x` along its heading, `y` to its left, `z` up (metres).
#[derive(Clone, Copy, Debug)]
struct Part {
    x: [f64; 2],
    y: [f64; 2],
    z: [f64; 2],
    colour: [f32; 3],
    /// Glass band on the side faces, as fractions of the part's height.
    glass: Option<[f64; 2]>,
}

const TYRE: [f32; 3] = [28.0, 28.0, 30.0];
const TAIL_LIGHT: [f32; 3] = [175.0, 25.0, 25.0];
const HEAD_LIGHT: [f32; 3] = [225.0, 225.0, 205.0];
const GLASS: [f32; 3] = [38.0, 46.0, 58.0];
const WINDOW: [f32; 3] = [52.0, 62.0, 78.0];

fn rgb(c: [u8; 3]) -> [f32; 3] {
    c.map(f32::from)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// The boxes that make up an object of its class.
fn parts(o: &WorldObject) -> Vec<Part> {
    let (l, w, h) = (o.length.max(0.05), o.width.max(0.05), o.height.max(0.05));
    let s = Shape {
        l,
        w,
        h,
        hl: 0.5 * l,
        hw: 0.5 * w,
        body: rgb(o.color),
        hash: unit_hash(
            u64::from(o.color[0]) | u64::from(o.color[1]) << 8 | u64::from(o.color[2]) << 16,
            (o.length * 1000.0) as u64,
        ),
    };
    match o.class.as_str() {
        "car" => car(&s),
        "truck" => truck(&s),
        "bus" => bus(&s),
        "pedestrian" => pedestrian(&s),
        "bicycle" => two_wheeler(&s, false),
        "motorcycle" => two_wheeler(&s, true),
        _ => vec![part([-s.hl, s.hl], [-s.hw, s.hw], [0.0, h], s.body)],
    }
}

/// An object's box and colour, as its parts are cut from them.
#[derive(Clone, Copy)]
struct Shape {
    /// Length, width and height (metres, at least 5 cm).
    l: f64,
    w: f64,
    h: f64,
    /// Half the length and half the width.
    hl: f64,
    hw: f64,
    /// The body's colour.
    body: [f32; 3],
    /// A number in [0, 1) fixed by the colour and the length (the variation of details).
    hash: f64,
}

impl Shape {
    /// Two tyres per axle at `axles` (x of each), radius `r`, tread width `tw`.
    fn wheels(&self, axles: &[f64], r: f64, tw: f64) -> Vec<Part> {
        let hw = self.hw;
        let mut v = Vec::new();
        for &ax in axles {
            for y in [[hw - tw, hw], [-hw, -hw + tw]] {
                v.push(part([ax - r, ax + r], y, [0.0, 2.0 * r], TYRE));
            }
        }
        v
    }
}

/// A box part without glass.
fn part(x: [f64; 2], y: [f64; 2], z: [f64; 2], colour: [f32; 3]) -> Part {
    Part {
        x,
        y,
        z,
        colour,
        glass: None,
    }
}

/// A car: four wheels, the body with its lights, the glass house on top.
fn car(s: &Shape) -> Vec<Part> {
    let Shape {
        l,
        w,
        h,
        hl,
        hw,
        body,
        ..
    } = *s;
    let r = (0.22 * h).min(0.34);
    let mut v = s.wheels(&[hl - 0.22 * l, -hl + 0.2 * l], r, 0.22f64.min(0.2 * w));
    let zb = 0.55 * h;
    // Lights stand 3 cm proud of the body's ends.
    let inset = 0.03f64.min(0.05 * l);
    v.push(part(
        [-hl + inset, hl - inset],
        [-0.985 * hw, 0.985 * hw],
        [0.8 * r, zb],
        body,
    ));
    let (lz0, lz1) = (zb - 0.32 * (zb - 0.8 * r), zb - 0.1 * (zb - 0.8 * r));
    for y in [[0.6 * hw, 0.95 * hw], [-0.95 * hw, -0.6 * hw]] {
        v.push(part([-hl, -hl + 2.0 * inset], y, [lz0, lz1], TAIL_LIGHT));
        v.push(part([hl - 2.0 * inset, hl], y, [lz0, lz1], HEAD_LIGHT));
    }
    v.push(Part {
        glass: Some([0.08, 0.88]),
        ..part(
            [-hl + 0.12 * l, hl - 0.33 * l],
            [-0.86 * hw, 0.86 * hw],
            [zb, h],
            body,
        )
    });
    v
}

/// A truck: its axles (three when long), a chassis, the cab with its windscreen and the cargo box.
fn truck(s: &Shape) -> Vec<Part> {
    let Shape {
        l,
        w,
        h,
        hl,
        hw,
        body,
        hash,
    } = *s;
    let r = 0.5f64.min(0.14 * h);
    let cab = 2.3f64.min(0.3 * l);
    let axles: Vec<f64> = if l > 7.0 {
        vec![hl - 1.1, -hl + 1.3, -hl + 2.5]
    } else {
        vec![hl - 0.9, -hl + 1.1]
    };
    let mut v = s.wheels(&axles, r, 0.3f64.min(0.2 * w));
    let ch = h.min(3.1).max(0.6 * h);
    let cargo = mix(body, [225.0, 225.0, 220.0], 0.35 + 0.5 * hash as f32);
    v.push(part(
        [-hl + 0.2, hl - 0.1],
        [-0.9 * hw, 0.9 * hw],
        [0.8 * r, 2.2 * r],
        [45.0, 45.0, 48.0],
    ));
    v.push(Part {
        glass: Some([0.6, 0.9]),
        ..part([hl - cab, hl], [-hw, hw], [1.2 * r, ch], body)
    });
    v.push(part([-hl, hl - cab - 0.2], [-hw, hw], [2.2 * r, h], cargo));
    v
}

/// A bus: two axles, a dark skirt and the body with its band of windows.
fn bus(s: &Shape) -> Vec<Part> {
    let Shape {
        l,
        w,
        h,
        hl,
        hw,
        body,
        ..
    } = *s;
    let r = 0.5f64.min(0.14 * h);
    let mut v = s.wheels(&[hl - 0.2 * l, -hl + 0.22 * l], r, 0.3f64.min(0.2 * w));
    let skirt = mix(body, [30.0, 30.0, 30.0], 0.6);
    v.push(part(
        [-hl, hl],
        [-0.99 * hw, 0.99 * hw],
        [0.8 * r, 1.3 * r],
        skirt,
    ));
    v.push(Part {
        glass: Some([0.3, 0.78]),
        ..part([-hl, hl], [-hw, hw], [1.3 * r, h], body)
    });
    v
}

/// A pedestrian: legs, torso and head.
fn pedestrian(s: &Shape) -> Vec<Part> {
    let Shape {
        l,
        w,
        h,
        body,
        hash,
        ..
    } = *s;
    let trousers = [
        [40.0, 42.0, 60.0],
        [30.0, 30.0, 32.0],
        [90.0, 90.0, 95.0],
        [150.0, 130.0, 100.0],
    ][(hash * 4.0) as usize % 4];
    let skin = mix(
        [235.0, 195.0, 160.0],
        [95.0, 65.0, 45.0],
        (hash * 7.0).fract() as f32,
    );
    let (bx, by) = ((0.3 * l).min(0.2), (0.4 * w).min(0.26));
    let head = (0.12 * h).min(0.22);
    vec![
        part(
            [-0.7 * bx, 0.7 * bx],
            [-0.75 * by, 0.75 * by],
            [0.0, 0.48 * h],
            trousers,
        ),
        part([-bx, bx], [-by, by], [0.48 * h, h - head - 0.04], body),
        part(
            [-0.5 * head, 0.5 * head],
            [-0.45 * head, 0.45 * head],
            [h - head, h],
            skin,
        ),
    ]
}

/// A bicycle or (`motor`) a motorcycle: two thin wheels, the frame or body, and a rider
/// when the box is tall enough.
fn two_wheeler(s: &Shape, motor: bool) -> Vec<Part> {
    let Shape {
        l,
        w,
        h,
        hl,
        hw,
        body,
        ..
    } = *s;
    // Two wheels (thin, with a gap between them), a frame or body, a rider.
    let r = if motor {
        0.32f64.min(0.16 * l)
    } else {
        0.34f64.min(0.2 * l)
    }
    .min(0.25 * h);
    let tw = if motor {
        0.07f64.min(0.2 * w)
    } else {
        0.025f64.min(0.2 * w)
    };
    let mut v = vec![
        part([-hl, -hl + 2.0 * r], [-tw, tw], [0.0, 2.0 * r], TYRE),
        part([hl - 2.0 * r, hl], [-tw, tw], [0.0, 2.0 * r], TYRE),
    ];
    if motor {
        v.push(part(
            [-hl + 0.6 * r, hl - 0.6 * r],
            [-0.6 * hw, 0.6 * hw],
            [0.8 * r, 2.6 * r],
            body,
        ));
    } else {
        v.push(part(
            [-hl + r, hl - r],
            [-0.8 * tw, 0.8 * tw],
            [1.3 * r, 1.3 * r + 0.07f64.min(0.5 * r)],
            body,
        ));
    }
    let seat = if motor {
        2.6 * r
    } else {
        1.3 * r + 0.07f64.min(0.5 * r)
    };
    if h > seat + 0.6 {
        let jacket = if motor {
            mix(body, [30.0, 30.0, 35.0], 0.6)
        } else {
            body
        };
        let (tx, ty) = (0.22f64.min(0.2 * l), 0.2f64.min(0.45 * w));
        let head = 0.24f64.min(0.15 * h);
        let hip = seat + 0.45 * (h - head - seat);
        v.push(part(
            [-0.5 * tx, 0.5 * tx],
            [-0.8 * ty, 0.8 * ty],
            [seat, hip],
            [45.0, 45.0, 60.0],
        ));
        v.push(part(
            [-1.2 * tx, 0.4 * tx],
            [-ty, ty],
            [hip, h - head],
            jacket,
        ));
        let helmet = if motor {
            mix(body, [20.0, 20.0, 20.0], 0.5)
        } else {
            [200.0, 165.0, 135.0]
        };
        v.push(part(
            [-0.8 * tx, -0.8 * tx + head],
            [-0.45 * head, 0.45 * head],
            [h - head, h],
            helmet,
        ));
    }
    v
}

/// The faces of a vertical prism over a convex footprint (either orientation).
fn prism(
    footprint: &[Point],
    z0: f64,
    z1: f64,
    colour: [f32; 3],
    finish: &dyn Fn(Point, Point) -> Finish,
) -> Vec<Face> {
    let n = footprint.len();
    if n < 3 || z1 <= z0 {
        return Vec::new();
    }
    let ccw: Vec<Point> = if geom::signed_area(footprint) >= 0.0 {
        footprint.to_vec()
    } else {
        footprint.iter().rev().copied().collect()
    };
    let mut faces = Vec::with_capacity(n + 2);
    for i in 0..n {
        let (a, b) = (ccw[i], ccw[(i + 1) % n]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        if len < 1e-9 {
            continue;
        }
        faces.push(Face {
            points: vec![
                [a[0], a[1], z0],
                [b[0], b[1], z0],
                [b[0], b[1], z1],
                [a[0], a[1], z1],
            ],
            normal: [dy / len, -dx / len, 0.0],
            colour,
            finish: finish(a, [dx / len, dy / len]),
        });
    }
    faces.push(Face {
        points: ccw.iter().map(|p| [p[0], p[1], z1]).collect(),
        normal: [0.0, 0.0, 1.0],
        colour,
        finish: Finish::Flat,
    });
    faces.push(Face {
        points: ccw.iter().rev().map(|p| [p[0], p[1], z0]).collect(),
        normal: [0.0, 0.0, -1.0],
        colour,
        finish: Finish::Flat,
    });
    faces
}

fn object_faces(o: &WorldObject, out: &mut Vec<Face>) {
    let (s, c) = o.heading.sin_cos();
    let to_world = |x: f64, y: f64| [o.center[0] + x * c - y * s, o.center[1] + x * s + y * c];
    for p in parts(o) {
        let fp = [
            to_world(p.x[1], p.y[1]),
            to_world(p.x[0], p.y[1]),
            to_world(p.x[0], p.y[0]),
            to_world(p.x[1], p.y[0]),
        ];
        let finish = |_: Point, _: Point| match p.glass {
            Some([f0, f1]) => Finish::Glass {
                z0: p.z[0] + f0 * (p.z[1] - p.z[0]),
                z1: p.z[0] + f1 * (p.z[1] - p.z[0]),
            },
            None => Finish::Flat,
        };
        out.extend(prism(&fp, p.z[0], p.z[1], p.colour, &finish));
    }
}

fn building_faces(index: usize, b: &Building, out: &mut Vec<Face>) {
    let wall = rgb(b.color);
    let grid = WindowGrid::for_building(index);
    let mut faces = prism(&b.footprint, 0.0, b.height.max(0.1), wall, &|a, along| {
        Finish::Windows {
            origin: a,
            along,
            grid,
        }
    });
    // Roofs are darker and greyer than the walls.
    if let Some(roof) = faces.iter_mut().find(|f| f.normal[2] > 0.5) {
        roof.colour = mix(wall, [85.0, 85.0, 88.0], 0.6);
    }
    out.extend(faces);
}

/// Soft shadows on the ground: the footprint swept away from the sun up to the object's
/// height (the convex hull of the footprint and its shadow), or a faint contact shadow
/// under the footprint when the sky is overcast.
pub(super) fn shadows(world: &World, look: &Look) -> Vec<Shadow> {
    let offset = |h: f64| -> Point {
        if !look.cast_shadows || look.sun[2] <= 0.05 {
            return [0.0, 0.0];
        }
        let k = h / look.sun[2];
        [-look.sun[0] * k, -look.sun[1] * k]
    };
    let cast = look.cast_shadows;
    let mut out = Vec::new();
    let mut add = |fp: &[Point], h: f64, soft: f64, dark: f32| {
        let o = offset(h);
        let mut pts: Vec<Point> = fp.to_vec();
        pts.extend(fp.iter().map(|p| [p[0] + o[0], p[1] + o[1]]));
        let hull = convex_hull(&pts);
        if let Some(s) = Shadow::new(hull, soft, dark) {
            out.push(s);
        }
    };
    for o in &world.objects {
        let fp = o.footprint();
        let (soft, dark) = if cast { (0.35, 0.9) } else { (0.6, 0.45) };
        // Small objects (people, bicycles) cast thin shadows: use their footprint only.
        add(&fp, o.height, soft, dark);
    }
    for b in &world.buildings {
        let (soft, dark) = if cast { (1.0, 0.9) } else { (1.5, 0.35) };
        add(&b.footprint, b.height, soft, dark);
    }
    out
}

/// Andrew's monotone chain; counter-clockwise, without collinear points.
fn convex_hull(points: &[Point]) -> Vec<Point> {
    let mut p: Vec<Point> = points
        .iter()
        .copied()
        .filter(|q| q[0].is_finite() && q[1].is_finite())
        .collect();
    p.sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: Point, a: Point, b: Point| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<Point> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Per-face constants of the pixel loop, in the camera frame.
struct Raster<'a> {
    cam: &'a Pinhole,
    width: usize,
    height: usize,
}

/// Draws every building and object into `rgb` / `inv_depth` (1 / camera z, larger is
/// nearer; z-buffered), nearest faces first so that hidden pixels are rejected before they
/// are shaded.
pub(super) fn draw(
    rgb: &mut [u8],
    inv_depth: &mut [f32],
    cam: &Pinhole,
    rig: &CameraRig,
    world: &World,
    look: &Look,
) {
    let mut faces = Vec::new();
    for (i, b) in world.buildings.iter().enumerate() {
        building_faces(i, b, &mut faces);
    }
    for o in &world.objects {
        object_faces(o, &mut faces);
    }
    let raster = Raster {
        cam,
        width: cam.width as usize,
        height: cam.height as usize,
    };
    if raster.width == 0 || raster.height == 0 {
        return;
    }
    let frame = Frame::new(rig);
    // Camera depth of each face's centroid, for the front-to-back order.
    let mut order: Vec<(f64, usize)> = faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let n = f.points.len().max(1) as f64;
            let c = f.points.iter().fold([0.0; 3], |acc, p| {
                [acc[0] + p[0] / n, acc[1] + p[1] / n, acc[2] + p[2] / n]
            });
            (frame.to_camera(c)[2], i)
        })
        .collect();
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for &(_, i) in &order {
        raster.face(rgb, inv_depth, rig, &frame, look, &faces[i]);
    }
}

/// The rig's world -> camera transform with its rotation computed once (the rig's own
/// [`CameraRig::world_to_camera`] recomputes it, three `sin_cos`, on every call); the same
/// arithmetic, so the same bits.
struct Frame {
    r: [[f64; 3]; 3],
    origin: [f64; 3],
}

impl Frame {
    fn new(rig: &CameraRig) -> Frame {
        Frame {
            r: rig.rotation(),
            origin: [rig.position[0], rig.position[1], rig.height],
        }
    }

    #[inline]
    fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [
            p[0] - self.origin[0],
            p[1] - self.origin[1],
            p[2] - self.origin[2],
        ];
        [dot(self.r[0], d), dot(self.r[1], d), dot(self.r[2], d)]
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Raster<'_> {
    fn face(
        &self,
        rgb: &mut [u8],
        inv_depth: &mut [f32],
        rig: &CameraRig,
        frame: &Frame,
        look: &Look,
        face: &Face,
    ) {
        let cam = self.cam;
        let r = &frame.r;
        let pts: Vec<[f64; 3]> = face.points.iter().map(|&p| frame.to_camera(p)).collect();
        // Normal in the camera frame; the plane is n . X = k.
        let n = [
            dot(r[0], face.normal),
            dot(r[1], face.normal),
            dot(r[2], face.normal),
        ];
        let k = dot(n, pts[0]);
        // Back faces (the camera, at the origin, is behind the plane) are skipped.
        if k >= -1e-9 {
            return;
        }
        let clipped = clip_near(&pts);
        if clipped.len() < 3 {
            return;
        }
        let uv: Vec<Point> = clipped
            .iter()
            .map(|p| [p[0] / p[2] * cam.fx + cam.cx, p[1] / p[2] * cam.fy + cam.cy])
            .collect();
        let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut umin, mut umax) = (f64::INFINITY, f64::NEG_INFINITY);
        for q in &uv {
            vmin = vmin.min(q[1]);
            vmax = vmax.max(q[1]);
            umin = umin.min(q[0]);
            umax = umax.max(q[0]);
        }
        let (wf, hf) = (self.width as f64, self.height as f64);
        if !(vmax >= 0.0 && vmin < hf && umax >= 0.0 && umin < wf) {
            return;
        }
        let light = look.light(face.normal);
        let base = face.colour.map(|c| c * light);
        // Per-pixel world height z = height + t * (rz . (a, b, 1)), and the along-wall
        // coordinate s = s_eye + t * (e . (a, b, 1)), for the finishes that need them.
        let rz = [r[0][2], r[1][2], r[2][2]];
        let (glass, windows) = match face.finish {
            Finish::Flat => (None, None),
            Finish::Glass { z0, z1 } => {
                let glass_light = 0.55 + 0.45 * light.min(1.2);
                (Some((z0, z1, GLASS.map(|c| c * glass_light))), None)
            }
            Finish::Windows {
                origin,
                along,
                grid,
            } => {
                let e = [along[0], along[1], 0.0];
                let ec = [dot(r[0], e), dot(r[1], e), dot(r[2], e)];
                let s_eye = (rig.position[0] - origin[0]) * along[0]
                    + (rig.position[1] - origin[1]) * along[1];
                // Slant of the wall seen from the camera, for the window filter width.
                let centre = clipped.iter().fold([0.0; 3], |acc, p| {
                    [acc[0] + p[0], acc[1] + p[1], acc[2] + p[2]]
                });
                let nc =
                    (centre[0] * centre[0] + centre[1] * centre[1] + centre[2] * centre[2]).sqrt();
                let slant = (dot(n, centre) / nc.max(1e-9)).abs().max(0.15);
                let win = grid.colour.map(|c| c * (0.6 + 0.4 * light.min(1.2)));
                (None, Some((ec, s_eye, slant, win, grid)))
            }
        };
        let top = face
            .points
            .iter()
            .map(|p| p[2])
            .fold(f64::NEG_INFINITY, f64::max);
        let j0 = vmin.ceil().max(0.0) as usize;
        let j1 = (vmax.ceil().min(hf) as usize).min(self.height);
        let m = uv.len();
        for j in j0..j1 {
            let v = j as f64;
            let (mut xl, mut xr) = (f64::INFINITY, f64::NEG_INFINITY);
            for e in 0..m {
                let (p, q) = (uv[e], uv[(e + 1) % m]);
                if (p[1] <= v) != (q[1] <= v) {
                    let x = p[0] + (v - p[1]) * (q[0] - p[0]) / (q[1] - p[1]);
                    xl = xl.min(x);
                    xr = xr.max(x);
                }
            }
            if xl.is_nan() || xr.is_nan() || xl >= xr {
                continue;
            }
            let i0 = xl.ceil().max(0.0) as usize;
            let i1 = (xr.ceil().min(wf).max(0.0) as usize).min(self.width);
            if i0 >= i1 {
                continue;
            }
            let b = (v - cam.cy) / cam.fy;
            let inv_fx = 1.0 / cam.fx;
            let row = j * self.width;
            // 1 / t = (n . (a, b, 1)) / k, linear along the row.
            let inv_k = 1.0 / k;
            let w_row = (n[1] * b + n[2] - n[0] * cam.cx * inv_fx) * inv_k;
            let w_step = n[0] * inv_fx * inv_k;
            for i in i0..i1 {
                let inv_t = w_row + i as f64 * w_step;
                let idx = row + i;
                // inv_depth >= 0, so this also rejects points behind the camera.
                let w = inv_t as f32;
                if w.is_nan() || w <= inv_depth[idx] {
                    continue;
                }
                inv_depth[idx] = w;
                let mut col = base;
                if let Some((z0, z1, g)) = glass {
                    let a = (i as f64 - cam.cx) * inv_fx;
                    let t = 1.0 / inv_t;
                    let z = rig.height + t * (rz[0] * a + rz[1] * b + rz[2]);
                    if z > z0 && z < z1 {
                        col = g;
                    }
                } else if let Some((ec, s_eye, slant, win, grid)) = windows {
                    let a = (i as f64 - cam.cx) * inv_fx;
                    let t = 1.0 / inv_t;
                    let z = rig.height + t * (rz[0] * a + rz[1] * b + rz[2]);
                    if z > grid.sill && z < top - 0.6 {
                        let s = s_eye + t * (ec[0] * a + ec[1] * b + ec[2]);
                        let fw_z = t / cam.fy;
                        let fw_s = t / (cam.fx * slant);
                        let cover = periodic_coverage(z - grid.sill, grid.floor, grid.height, fw_z)
                            * periodic_coverage(
                                s - 0.5 * (grid.spacing - grid.width),
                                grid.spacing,
                                grid.width,
                                fw_s,
                            );
                        col = mix(base, win, cover as f32);
                    }
                }
                let px = &mut rgb[3 * idx..3 * idx + 3];
                px[0] = to_u8(col[0]);
                px[1] = to_u8(col[1]);
                px[2] = to_u8(col[2]);
            }
        }
    }
}

/// The part of a convex polygon (camera frame) with `z >= NEAR` (Sutherland–Hodgman
/// against one plane).
pub(super) fn clip_near(pts: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(pts.len() + 2);
    let n = pts.len();
    for i in 0..n {
        let (s, e) = (pts[(i + n - 1) % n], pts[i]);
        let (sin, ein) = (s[2] >= NEAR, e[2] >= NEAR);
        if ein != sin {
            let t = (NEAR - s[2]) / (e[2] - s[2]);
            out.push([s[0] + t * (e[0] - s[0]), s[1] + t * (e[1] - s[1]), NEAR]);
        }
        if ein {
            out.push(e);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_matches_the_rig_bit_for_bit() {
        let mut rig = super::super::fixtures::rig(200, 112);
        rig.position = [3.5, -7.25];
        rig.heading = 2.3;
        rig.pitch = 0.031;
        rig.roll = -0.017;
        let frame = Frame::new(&rig);
        let mut rng = geom::Rng::new(5);
        for _ in 0..1000 {
            let p = [
                rng.range(-80.0, 80.0),
                rng.range(-80.0, 80.0),
                rng.range(0.0, 20.0),
            ];
            assert_eq!(frame.to_camera(p), rig.world_to_camera(p));
        }
    }

    #[test]
    fn hull_of_a_square_and_its_centre() {
        let h = convex_hull(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]);
        assert_eq!(h.len(), 4);
        assert!((geom::signed_area(&h) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn near_clip_keeps_the_front_part() {
        let quad = [
            [-1.0, 0.0, -1.0],
            [1.0, 0.0, -1.0],
            [1.0, 0.0, 3.0],
            [-1.0, 0.0, 3.0],
        ];
        let c = clip_near(&quad);
        assert_eq!(c.len(), 4);
        assert!(c.iter().all(|p| p[2] >= NEAR - 1e-12));
        assert!(clip_near(&[[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -2.0]]).is_empty());
    }

    #[test]
    fn every_class_stays_inside_its_footprint_and_height() {
        for (class, l, w, h) in [
            ("car", 4.6, 1.9, 1.6),
            ("truck", 8.0, 2.5, 3.5),
            ("bus", 11.0, 2.9, 3.4),
            ("pedestrian", 0.7, 0.7, 1.75),
            ("bicycle", 1.8, 0.6, 1.7),
            ("motorcycle", 2.1, 0.8, 1.5),
            ("trailer", 10.0, 2.5, 3.8),
        ] {
            let o = WorldObject {
                class: class.into(),
                center: [0.0, 0.0],
                length: l,
                width: w,
                height: h,
                heading: 0.0,
                color: [120, 30, 30],
            };
            for p in parts(&o) {
                assert!(
                    p.x[0] >= -l / 2.0 - 1e-9 && p.x[1] <= l / 2.0 + 1e-9,
                    "{class} {p:?}"
                );
                assert!(
                    p.y[0] >= -w / 2.0 - 1e-9 && p.y[1] <= w / 2.0 + 1e-9,
                    "{class} {p:?}"
                );
                assert!(
                    p.z[0] >= 0.0 && p.z[1] <= h + 1e-9 && p.z[0] < p.z[1],
                    "{class} {p:?}"
                );
            }
        }
    }
}
