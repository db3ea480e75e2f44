//! The seeded world generator: a local road map around the ego car, with everything on
//! it, and the camera rig that looks at it.
//!
//! [`generate_world`] draws, from one [`Rng`], in this order:
//!
//! 1. a **road network** in a map of radius [`WorldConfig::map_radius`] (about 200 m
//!    across) from one of three templates: a corridor without intersections, one
//!    intersection, or two intersections joined by a straight road. Intersections have 3
//!    arms (T or Y) or 4 arms, at least 60 degrees apart. Roads are chains of dead-straight
//!    pieces and constant-curvature arcs, with 1–4 lanes per direction of 3.0–3.7 m; a
//!    side of a road may add or drop its outermost lane over a 25–45 m taper (a lane
//!    splitting into two, or two merging into one);
//! 2. **map lanes**: every road lane cut into sections of 15–45 m (as real maps cut lanes
//!    at lane-section boundaries), and lane **connectors** through each intersection
//!    (cubic Hermite curves, left / right / straight), all sampled at most 0.45 m apart,
//!    with successor links whose end points are identical;
//! 3. **markings** (separator solid or double, dashed lane lines, solid edge lines, stop
//!    lines at every intersection entry, crosswalks at some arms), **surfaces** (sidewalks,
//!    asphalt, grass background) and **buildings** beyond the sidewalks;
//! 4. the **ego** pose on a lane, biased towards approaching an intersection or a taper;
//! 5. **objects**: vehicles on lanes along the lane direction, pedestrians and bicycles on
//!    sidewalks and crosswalks, none overlapping each other or the ego car;
//! 6. the **camera** (intrinsics, height, pitch, roll; see [`WorldConfig`]);
//! 7. the **traffic side**: everything above is built for right-hand traffic; a
//!    left-hand-traffic world is its mirror image (`y -> -y`), which puts the traffic on
//!    the left, turns right turns into left turns and makes the curb lane the left one,
//!    exactly as in left-hand countries.
//!
//! The same seed gives the same world on every platform (the generator uses only
//! [`Rng`] and no hashed collections).

mod dress;
mod ego;
mod lanes;
mod network;
mod objects;
mod road;

use geom::{Pinhole, Rng};
use serde::{Deserialize, Serialize};

use crate::world::{CameraRig, LaneKind, SurfaceKind, Turn, World};

/// Relative weights of the road-network templates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TemplateWeights {
    /// One road through the map, without intersections (splits and merges possible).
    pub corridor: f64,
    /// One 3- or 4-way intersection near the map centre.
    pub one_intersection: f64,
    /// Two intersections joined by a road.
    pub two_intersections: f64,
}

impl Default for TemplateWeights {
    fn default() -> Self {
        TemplateWeights {
            corridor: 0.25,
            one_intersection: 0.45,
            two_intersections: 0.30,
        }
    }
}

/// Relative weights of where the ego is placed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EgoWeights {
    /// On an incoming lane, [`WorldConfig::approach_distance`] before an intersection.
    pub approach_intersection: f64,
    /// On a lane, [`WorldConfig::approach_distance`] before a lane split or merge.
    pub approach_split_or_merge: f64,
    /// Inside an intersection, on a connector.
    pub in_intersection: f64,
    /// Anywhere on a road lane near the map centre.
    pub anywhere: f64,
}

impl Default for EgoWeights {
    fn default() -> Self {
        EgoWeights {
            approach_intersection: 0.5,
            approach_split_or_merge: 0.15,
            in_intersection: 0.07,
            anywhere: 0.28,
        }
    }
}

/// Every knob of the world generator. Ranges `[lo, hi]` are drawn uniformly.
///
/// The camera follows nuScenes' CAM_FRONT (fx = fy = 1266.4 px at 1600 x 900) scaled to
/// the output width: 633.2 px at the default 800 x 448 (the paper resizes to 800 wide and
/// crops to 448 rows). The principal point is the image centre plus a small uniform
/// jitter (nuScenes' own is 16 px right and 42 px below the centre of its 1600 x 900
/// image; we keep it near the centre so that the horizon sits mid-image, and jitter it so
/// that a model cannot rely on an exact value).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Image width the camera is made for (pixels).
    pub image_width: u32,
    /// Image height the camera is made for (pixels).
    pub image_height: u32,
    /// Focal length (pixels) at an image width of 1600; scaled by `image_width / 1600`.
    pub focal_at_1600: f64,
    /// Relative focal-length jitter (uniform in `[-j, j]`, same for fx and fy).
    pub focal_jitter: f64,
    /// Principal-point jitter in pixels (uniform in `[-j, j]`, each axis).
    pub principal_jitter: f64,
    /// Camera height above the ground (metres).
    pub camera_height: [f64; 2],
    /// Pitch jitter (degrees, uniform in `[-j, j]`; positive looks down).
    pub pitch_jitter_deg: f64,
    /// Roll jitter (degrees, uniform in `[-j, j]`).
    pub roll_jitter_deg: f64,
    /// Lateral offset of the ego from its lane's centreline (metres, uniform in `[-j, j]`).
    pub lateral_jitter: f64,
    /// Ego heading jitter relative to its lane (degrees, uniform in `[-j, j]`).
    pub heading_jitter_deg: f64,
    /// Probability of a left-hand-traffic world.
    pub left_hand_traffic_probability: f64,
    /// Roads extend this far from the map centre (metres).
    pub map_radius: f64,
    /// The ego stays within this distance of the map centre (metres).
    pub ego_max_radius: f64,
    /// Template weights.
    pub template_weights: TemplateWeights,
    /// Probability that an intersection has four arms (else three).
    pub four_way_probability: f64,
    /// Jitter of the arm directions of an intersection (degrees).
    pub arm_angle_jitter_deg: f64,
    /// Distance between the two intersections of the two-intersection template (metres).
    pub node_distance: [f64; 2],
    /// Curb radius at intersection corners (metres).
    pub curb_radius: [f64; 2],
    /// Relative weights of 1, 2, 3, 4 lanes per direction.
    pub lane_count_weights: [f64; 4],
    /// Lane width (metres).
    pub lane_width: [f64; 2],
    /// Asphalt beyond the outermost lane (metres).
    pub shoulder: f64,
    /// Probability that a piece of a road chain is an arc.
    pub curve_probability: f64,
    /// Radius of arcs (metres).
    pub curve_radius: [f64; 2],
    /// Probability that a side of a road adds or drops a lane (split or merge).
    pub taper_probability: f64,
    /// Probability that the map has sidewalks.
    pub sidewalk_probability: f64,
    /// Sidewalk width (metres).
    pub sidewalk_width: [f64; 2],
    /// Probability that an intersection arm has a crosswalk (needs sidewalks).
    pub crosswalk_probability: f64,
    /// Probability that the separator between directions is yellow.
    pub yellow_separator_probability: f64,
    /// Building density (0: none, 1: dense), drawn per world.
    pub building_density: [f64; 2],
    /// Traffic density (vehicles per lane length, relative), drawn per world.
    pub traffic_density: [f64; 2],
    /// Pedestrian density (relative), drawn per world.
    pub pedestrian_density: [f64; 2],
    /// Objects are placed only within this distance of the ego (metres).
    pub object_radius: f64,
    /// Ego placement weights.
    pub ego: EgoWeights,
    /// Distance before an intersection or taper when the ego approaches one (metres).
    pub approach_distance: [f64; 2],
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            image_width: 800,
            image_height: 448,
            focal_at_1600: 1266.4,
            focal_jitter: 0.01,
            principal_jitter: 4.0,
            camera_height: [1.5, 1.8],
            pitch_jitter_deg: 1.5,
            roll_jitter_deg: 1.0,
            lateral_jitter: 0.5,
            heading_jitter_deg: 5.0,
            left_hand_traffic_probability: 0.4,
            map_radius: 105.0,
            ego_max_radius: 60.0,
            template_weights: TemplateWeights::default(),
            four_way_probability: 0.55,
            arm_angle_jitter_deg: 12.0,
            node_distance: [55.0, 90.0],
            curb_radius: [3.0, 8.0],
            lane_count_weights: [0.4, 0.35, 0.17, 0.08],
            lane_width: [3.0, 3.7],
            shoulder: 0.4,
            curve_probability: 0.35,
            curve_radius: [40.0, 250.0],
            taper_probability: 0.3,
            sidewalk_probability: 0.85,
            sidewalk_width: [1.8, 4.0],
            crosswalk_probability: 0.5,
            yellow_separator_probability: 0.4,
            building_density: [0.0, 1.0],
            traffic_density: [0.2, 1.0],
            pedestrian_density: [0.0, 1.0],
            object_radius: 90.0,
            ego: EgoWeights::default(),
            approach_distance: [2.0, 40.0],
        }
    }
}

impl WorldConfig {
    /// Checks the knobs: ranges ordered and finite, probabilities in `[0, 1]`, weights
    /// non-negative with a positive sum, sizes positive.
    ///
    /// # Errors
    /// A message naming the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let ranges = [
            ("camera_height", self.camera_height, 0.1),
            ("node_distance", self.node_distance, 40.0),
            ("curb_radius", self.curb_radius, 0.5),
            ("lane_width", self.lane_width, 1.0),
            ("curve_radius", self.curve_radius, 10.0),
            ("sidewalk_width", self.sidewalk_width, 0.0),
            ("building_density", self.building_density, 0.0),
            ("traffic_density", self.traffic_density, 0.0),
            ("pedestrian_density", self.pedestrian_density, 0.0),
            ("approach_distance", self.approach_distance, 0.0),
        ];
        for (name, [lo, hi], min) in ranges {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min) {
                return Err(format!(
                    "{name}: expected a range [lo, hi] with {min} <= lo <= hi, found [{lo}, {hi}]"
                ));
            }
        }
        let probs = [
            (
                "left_hand_traffic_probability",
                self.left_hand_traffic_probability,
            ),
            ("four_way_probability", self.four_way_probability),
            ("curve_probability", self.curve_probability),
            ("taper_probability", self.taper_probability),
            ("sidewalk_probability", self.sidewalk_probability),
            ("crosswalk_probability", self.crosswalk_probability),
            (
                "yellow_separator_probability",
                self.yellow_separator_probability,
            ),
        ];
        for (name, p) in probs {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!(
                    "{name}: expected a probability in [0, 1], found {p}"
                ));
            }
        }
        let weights: [(&str, &[f64]); 3] = [
            ("lane_count_weights", &self.lane_count_weights),
            (
                "template_weights",
                &[
                    self.template_weights.corridor,
                    self.template_weights.one_intersection,
                    self.template_weights.two_intersections,
                ],
            ),
            (
                "ego",
                &[
                    self.ego.approach_intersection,
                    self.ego.approach_split_or_merge,
                    self.ego.in_intersection,
                    self.ego.anywhere,
                ],
            ),
        ];
        for (name, w) in weights {
            if w.iter().any(|x| !(x.is_finite() && *x >= 0.0)) || w.iter().sum::<f64>() <= 0.0 {
                return Err(format!(
                    "{name}: expected non-negative weights with a positive sum, found {w:?}"
                ));
            }
        }
        let positive = [
            ("focal_at_1600", self.focal_at_1600),
            ("map_radius", self.map_radius),
            ("ego_max_radius", self.ego_max_radius),
            ("object_radius", self.object_radius),
        ];
        for (name, x) in positive {
            if !(x.is_finite() && x > 0.0) {
                return Err(format!("{name}: expected a positive number, found {x}"));
            }
        }
        let jitters = [
            ("focal_jitter", self.focal_jitter),
            ("principal_jitter", self.principal_jitter),
            ("pitch_jitter_deg", self.pitch_jitter_deg),
            ("roll_jitter_deg", self.roll_jitter_deg),
            ("lateral_jitter", self.lateral_jitter),
            ("heading_jitter_deg", self.heading_jitter_deg),
            ("arm_angle_jitter_deg", self.arm_angle_jitter_deg),
            ("shoulder", self.shoulder),
        ];
        for (name, x) in jitters {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!("{name}: expected a non-negative number, found {x}"));
            }
        }
        if self.arm_angle_jitter_deg > 14.0 {
            return Err(format!(
                "arm_angle_jitter_deg: at most 14 (arms must stay 60 degrees apart), found {}",
                self.arm_angle_jitter_deg
            ));
        }
        if self.image_width == 0 || self.image_height == 0 {
            return Err(format!(
                "image size: expected positive sizes, found {} x {}",
                self.image_width, self.image_height
            ));
        }
        Ok(())
    }

    /// The camera intrinsics before jitter: fx = fy = `focal_at_1600 * width / 1600`,
    /// principal point at the image centre.
    pub fn nominal_intrinsics(&self) -> Pinhole {
        let f = self.focal_at_1600 * f64::from(self.image_width) / 1600.0;
        Pinhole {
            fx: f,
            fy: f,
            cx: f64::from(self.image_width) / 2.0,
            cy: f64::from(self.image_height) / 2.0,
            width: self.image_width,
            height: self.image_height,
        }
    }
}

/// A real camera the synthetic ego camera is made like: its field of view (focal length
/// for its image width), its image's aspect, how high it is mounted, and how much its pitch
/// and roll vary (the road's and the car's motion). [`RigPreset::apply`] sets them in a
/// [`WorldConfig`]; the image size may then be any multiple of the native one (the
/// intrinsics scale with it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RigPreset {
    /// [`WorldConfig::default`]'s camera: nuScenes' field of view, mounted 1.5-1.8 m up,
    /// pitch within 1.5 degrees, roll within 1 degree.
    Default,
    /// nuScenes `CAM_FRONT`: 1600 x 900, fx 1266.4 (its calibration), mounted about
    /// 1.51 m above the ground, pitched about 0.3 degrees down (the frame of `testdata/`).
    NuscenesFront,
    /// Argoverse 2 `ring_front_center`: 1550 x 2048 portrait, fx 1776.0, mounted about
    /// 1.40 m above the ego frame's ground, level to 0.04 degrees, rolled 0.3 degrees (the
    /// log of `testdata/`).
    Av2FrontCenter,
}

impl RigPreset {
    /// The preset's native image size (width, height).
    pub fn native_size(self) -> (u32, u32) {
        match self {
            RigPreset::Default => (800, 448),
            RigPreset::NuscenesFront => (1600, 900),
            RigPreset::Av2FrontCenter => (1550, 2048),
        }
    }

    /// `cfg` with this camera, for images of `size` (width, height): the focal length
    /// scales with the width; the mounting height is drawn around the preset's, the pitch
    /// and roll about its own (as jitter around zero: the renderer's rig has no fixed
    /// offset, so the preset's small mean pitch and roll are within the jitter).
    pub fn apply(self, cfg: &WorldConfig, size: (u32, u32)) -> WorldConfig {
        let (focal_at_1600, camera_height, pitch, roll) = match self {
            RigPreset::Default => {
                let d = WorldConfig::default();
                (
                    d.focal_at_1600,
                    d.camera_height,
                    d.pitch_jitter_deg,
                    d.roll_jitter_deg,
                )
            }
            RigPreset::NuscenesFront => (1266.417, [1.46, 1.56], 1.0, 0.6),
            RigPreset::Av2FrontCenter => (1776.041 * 1600.0 / 1550.0, [1.35, 1.45], 1.0, 0.6),
        };
        WorldConfig {
            image_width: size.0,
            image_height: size.1,
            focal_at_1600,
            camera_height,
            pitch_jitter_deg: pitch,
            roll_jitter_deg: roll,
            ..cfg.clone()
        }
    }
}

/// The generator for sample `index` of a dataset with seed `seed`: independent streams
/// per sample (so samples can be generated in any order or in parallel), reproducible.
pub fn sample_rng(seed: u64, index: u64) -> Rng {
    let a = Rng::new(seed).next_u64();
    let b = Rng::new(index.wrapping_add(0x5851_F42D_4C95_7F2D)).next_u64();
    Rng::new(a ^ b)
}

/// The version of the generator, recorded in dataset metadata: bump it whenever the same
/// seed and config would give a different world.
pub const GENERATOR_VERSION: u32 = 1;

/// Draws a world and the camera rig of the ego car in it (see the [module docs](self)).
///
/// The config should have passed [`WorldConfig::validate`]; out-of-range knobs give
/// unrealistic (but still well-formed) worlds.
pub fn generate_world(rng: &mut Rng, cfg: &WorldConfig) -> (World, CameraRig) {
    let net = network::network(rng, cfg);
    let lanes = lanes::build(rng, &net);
    let markings = dress::markings(&net);
    let mut occ = dress::Occupancy::new(cfg.map_radius + 40.0);
    let surfaces = dress::surfaces(&net, &mut occ);
    let buildings = dress::buildings(rng, cfg, &net, &mut occ);
    let pose = ego::place(rng, cfg, &net, &lanes);
    // Jitter the ego within its lane.
    let lateral = rng.range(-cfg.lateral_jitter, cfg.lateral_jitter);
    let dh = rng
        .range(-cfg.heading_jitter_deg, cfg.heading_jitter_deg)
        .to_radians();
    let (s, c) = pose.heading.sin_cos();
    let pose = ego::EgoPose {
        position: [
            pose.position[0] - lateral * s,
            pose.position[1] + lateral * c,
        ],
        heading: pose.heading + dh,
    };
    let objects = objects::place(rng, cfg, &net, &lanes, &pose);

    let nominal = cfg.nominal_intrinsics();
    let f = nominal.fx * (1.0 + rng.range(-cfg.focal_jitter, cfg.focal_jitter));
    let pj = cfg.principal_jitter;
    let intrinsics = Pinhole {
        fx: f,
        fy: f,
        cx: nominal.cx + rng.range(-pj, pj),
        cy: nominal.cy + rng.range(-pj, pj),
        ..nominal
    };
    let mut rig = CameraRig {
        intrinsics,
        position: pose.position,
        heading: pose.heading,
        height: rng.range(cfg.camera_height[0], cfg.camera_height[1]),
        pitch: rng
            .range(-cfg.pitch_jitter_deg, cfg.pitch_jitter_deg)
            .to_radians(),
        roll: rng
            .range(-cfg.roll_jitter_deg, cfg.roll_jitter_deg)
            .to_radians(),
    };
    let left_hand = rng.uniform() < cfg.left_hand_traffic_probability;
    let mut world = World {
        lanes: lanes.lanes,
        markings,
        surfaces,
        background: SurfaceKind::Grass,
        buildings,
        objects,
        left_hand_traffic: false,
        intersections: net.nodes.len(),
    };
    if left_hand {
        mirror(&mut world, &mut rig);
    }
    (world, rig)
}

/// Mirrors a world and its rig across the x axis (`y -> -y`): right-hand traffic becomes
/// left-hand traffic. Headings are negated, turns swap sides, polygons are reversed so that
/// they keep their orientation.
fn mirror(world: &mut World, rig: &mut CameraRig) {
    let m = |p: &mut geom::Point| p[1] = -p[1];
    for lane in &mut world.lanes {
        lane.centerline.iter_mut().for_each(m);
        if let LaneKind::Connector(t) = lane.kind {
            lane.kind = LaneKind::Connector(match t {
                Turn::Left => Turn::Right,
                Turn::Right => Turn::Left,
                Turn::Straight => Turn::Straight,
            });
        }
    }
    for mk in &mut world.markings {
        mk.polyline.iter_mut().for_each(m);
    }
    for s in &mut world.surfaces {
        s.polygon.iter_mut().for_each(m);
        s.polygon.reverse();
    }
    for b in &mut world.buildings {
        b.footprint.iter_mut().for_each(m);
        b.footprint.reverse();
    }
    for o in &mut world.objects {
        m(&mut o.center);
        o.heading = -o.heading;
    }
    world.left_hand_traffic = !world.left_hand_traffic;
    m(&mut rig.position);
    rig.heading = -rig.heading;
    rig.roll = -rig.roll;
}

#[cfg(test)]
mod tests;
