//! Arcline paths (the centerlines of the nuScenes map expansion) to poses, the way
//! nuscenes-devkit's `arcline_path_utils.discretize` does it, so that our centerlines are
//! the reference code's point for point.
//!
//! A path is three segments of constant curvature `sign / radius` (sign +1 for `L`, -1 for
//! `R`, 0 for `S`), each a pose increment `(1, 0, κ)` per metre (the Lie algebra of SE(2)).
//! Moving `s` metres along a segment of curvature κ from pose `p` gives `p ∘ exp(s·(1, 0, κ))`.
//! The path is sampled at `n = max(ceil(L / res) + 1, 2)` equally spaced arc lengths
//! `i · L / (n - 1)`, including both ends. The devkit's bookkeeping is kept exactly: it moves
//! to the next segment at most once per sample (a segment shorter than one step is then
//! partly sampled with the following segment's curvature, as in the devkit), and re-anchors
//! there with the exact pose at that length.

use std::f64::consts::PI;

use super::map::ArclinePath;

/// The resolution the reference code discretises lanes at, metres.
pub const RESOLUTION: f64 = 0.25;

/// A pose in the map plane: `(x, y, yaw)`, metres and radians.
pub type Pose2 = [f64; 3];

/// What is wrong with an arcline path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArclineError {
    /// The shape is not one of the six the devkit knows.
    #[error("shape {0:?} is not one of LSL, LSR, RSL, RSR, LRL, RLR")]
    Shape(String),
    /// Radius or segment lengths that are not finite, a non-positive radius or a negative
    /// length.
    #[error("{0}")]
    Numbers(String),
}

/// The angle in `[-pi, pi)` (Python's floored modulo, as the devkit's `principal_value`).
pub(crate) fn principal_value(angle: f64) -> f64 {
    (angle + PI).rem_euclid(2.0 * PI) - PI
}

/// Turn direction of each segment: +1 left, -1 right, 0 straight.
pub(crate) fn segment_signs(shape: &str) -> Result<[f64; 3], ArclineError> {
    let signs = match shape {
        "LSL" => [1.0, 0.0, 1.0],
        "LSR" => [1.0, 0.0, -1.0],
        "RSL" => [-1.0, 0.0, 1.0],
        "RSR" => [-1.0, 0.0, -1.0],
        "LRL" => [1.0, -1.0, 1.0],
        "RLR" => [-1.0, 1.0, -1.0],
        other => return Err(ArclineError::Shape(other.to_string())),
    };
    Ok(signs)
}

/// The pose increment of `step` metres along a segment of curvature `kappa`, in the frame of
/// the segment's start.
fn step_along(kappa: f64, step: f64) -> Pose2 {
    let theta = kappa * step;
    if kappa.abs() < 1e-6 {
        [step, 0.0, theta]
    } else {
        let (s, c) = theta.sin_cos();
        [s / kappa, (1.0 - c) / kappa, theta]
    }
}

/// `pose ∘ t`: the increment `t` applied in the frame of `pose`.
fn compose(pose: Pose2, t: Pose2) -> Pose2 {
    let (s, c) = pose[2].sin_cos();
    [
        c * t[0] - s * t[1] + pose[0],
        s * t[0] + c * t[1] + pose[1],
        principal_value(pose[2] + t[2]),
    ]
}

/// The longest arcline path accepted, metres. Real paths are tens to hundreds of metres;
/// the cap keeps a corrupt length from allocating gigabytes of poses (a path of `L` metres
/// is `L / resolution` poses).
pub const MAX_PATH_LENGTH: f64 = 10_000.0;

/// A checked arcline path: curvatures per segment and lengths.
struct Path {
    start: Pose2,
    kappa: [f64; 3],
    lengths: [f64; 3],
}

impl Path {
    fn new(path: &ArclinePath) -> Result<Path, ArclineError> {
        let signs = segment_signs(&path.shape)?;
        let r = path.radius;
        if !r.is_finite() || r <= 0.0 {
            return Err(ArclineError::Numbers(format!(
                "radius {r} is not a positive number"
            )));
        }
        if path
            .segment_length
            .iter()
            .any(|l| !l.is_finite() || *l < 0.0)
        {
            return Err(ArclineError::Numbers(format!(
                "segment_length {:?} must be three non-negative numbers",
                path.segment_length
            )));
        }
        let length: f64 = path.segment_length.iter().sum();
        if length > MAX_PATH_LENGTH {
            return Err(ArclineError::Numbers(format!(
                "segment_length {:?} adds up to {length:?} m, longer than any lane \
                 (at most {MAX_PATH_LENGTH} m)",
                path.segment_length
            )));
        }
        if path.start_pose.iter().any(|v| !v.is_finite()) {
            return Err(ArclineError::Numbers(format!(
                "start_pose {:?} is not finite",
                path.start_pose
            )));
        }
        Ok(Path {
            start: path.start_pose,
            kappa: signs.map(|s| s / r),
            lengths: path.segment_length,
        })
    }

    fn length(&self) -> f64 {
        self.lengths.iter().sum()
    }

    /// The devkit's `pose_at_length`: the pose `pos` metres along the path (clamped).
    fn pose_at(&self, pos: f64) -> Pose2 {
        let mut pos = pos.clamp(0.0, self.length());
        let mut pose = self.start;
        for i in 0..3 {
            let l = self.lengths[i];
            if pos <= l {
                return compose(pose, step_along(self.kappa[i], pos));
            }
            pose = compose(pose, step_along(self.kappa[i], l));
            pos -= l;
        }
        pose
    }
}

/// The length of a path, metres (the sum of its segment lengths).
pub fn path_length(path: &ArclinePath) -> f64 {
    path.segment_length.iter().sum()
}

/// The number of poses [`discretize`] returns for a path of length `length`:
/// `max(ceil(length / resolution) + 1, 2)`.
pub(crate) fn point_count(length: f64, resolution: f64) -> usize {
    let n = (length / resolution).ceil() + 1.0;
    if n.is_finite() && n > 2.0 {
        n as usize
    } else {
        2
    }
}

/// Poses along one arcline path every `resolution` metres at most (equal steps, both ends
/// included), as the devkit's `discretize`.
///
/// # Errors
/// An unknown shape or invalid numbers.
pub fn discretize(path: &ArclinePath, resolution: f64) -> Result<Vec<Pose2>, ArclineError> {
    let mut out = Vec::new();
    discretize_into(path, resolution, &mut out)?;
    Ok(out)
}

fn discretize_into(
    path: &ArclinePath,
    resolution: f64,
    out: &mut Vec<Pose2>,
) -> Result<(), ArclineError> {
    if !(resolution.is_finite() && resolution > 0.0) {
        return Err(ArclineError::Numbers(format!(
            "resolution {resolution} is not a positive number"
        )));
    }
    let p = Path::new(path)?;
    let length = p.length();
    let n = point_count(length, resolution);
    let step = length / (n - 1) as f64;
    let cumulative = [p.lengths[0], p.lengths[0] + p.lengths[1], length + step];
    let mut anchor = p.start;
    let mut segment = 0;
    let mut anchor_s = 0.0;
    out.reserve(n);
    for i in 0..n {
        let s = i as f64 * step;
        if s > cumulative[segment] {
            anchor = p.pose_at(s);
            anchor_s = s;
            segment += 1;
        }
        out.push(compose(anchor, step_along(p.kappa[segment], s - anchor_s)));
    }
    Ok(())
}

/// Poses along a lane (its list of arcline paths, one after the other; the end of one path
/// and the start of the next are both kept), as the devkit's `discretize_lane`.
///
/// # Errors
/// The index of the bad path and what is wrong with it.
pub fn discretize_lane(
    paths: &[ArclinePath],
    resolution: f64,
) -> Result<Vec<Pose2>, (usize, ArclineError)> {
    let mut out = Vec::new();
    for (i, p) in paths.iter().enumerate() {
        discretize_into(p, resolution, &mut out).map_err(|e| (i, e))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(start: Pose2, end: Pose2, shape: &str, radius: f64, lengths: [f64; 3]) -> ArclinePath {
        ArclinePath {
            start_pose: start,
            end_pose: end,
            shape: shape.into(),
            radius,
            segment_length: lengths,
        }
    }

    #[test]
    fn principal_value_is_pythons() {
        assert_eq!(principal_value(PI), -PI);
        assert_eq!(principal_value(-PI), -PI);
        assert!((principal_value(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((principal_value(0.5) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn point_count_follows_the_devkit_formula() {
        assert_eq!(point_count(0.0, 0.25), 2);
        assert_eq!(point_count(0.1, 0.25), 2);
        assert_eq!(point_count(0.25, 0.25), 2);
        assert_eq!(point_count(0.26, 0.25), 3);
        assert_eq!(point_count(10.0, 0.25), 41);
    }

    #[test]
    fn a_straight_path_is_a_line_of_equal_steps() {
        let p = path(
            [1.0, 2.0, 0.0],
            [11.0, 2.0, 0.0],
            "LSR",
            1.0,
            [0.0, 10.0, 0.0],
        );
        let poses = discretize(&p, 0.25).expect("valid");
        assert_eq!(poses.len(), 41);
        for (i, q) in poses.iter().enumerate() {
            assert!((q[0] - (1.0 + 0.25 * i as f64)).abs() < 1e-9, "{i}: {q:?}");
            assert!((q[1] - 2.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_left_quarter_circle_ends_where_geometry_says() {
        let r = 10.0;
        let p = path(
            [0.0, 0.0, 0.0],
            [r, r, PI / 2.0],
            "LSL",
            r,
            [r * PI / 2.0, 0.0, 0.0],
        );
        let poses = discretize(&p, 0.25).expect("valid");
        let last = poses[poses.len() - 1];
        assert!(
            (last[0] - r).abs() < 1e-9 && (last[1] - r).abs() < 1e-9,
            "{last:?}"
        );
        assert!((last[2] - PI / 2.0).abs() < 1e-9);
        for q in &poses {
            let d = (q[0] * q[0] + (q[1] - r) * (q[1] - r)).sqrt();
            assert!((d - r).abs() < 1e-9, "off the circle: {q:?}");
        }
    }

    #[test]
    fn bad_paths_are_errors() {
        let mut p = path([0.0; 3], [0.0; 3], "LXL", 1.0, [1.0, 1.0, 1.0]);
        assert!(matches!(discretize(&p, 0.25), Err(ArclineError::Shape(_))));
        p.shape = "LSL".into();
        p.radius = 0.0;
        assert!(matches!(
            discretize(&p, 0.25),
            Err(ArclineError::Numbers(_))
        ));
        p.radius = 1.0;
        p.segment_length = [1.0, f64::NAN, 0.0];
        assert!(matches!(
            discretize(&p, 0.25),
            Err(ArclineError::Numbers(_))
        ));
        let lane = [
            path([0.0; 3], [1.0, 0.0, 0.0], "LSL", 1.0, [0.0, 1.0, 0.0]),
            p,
        ];
        assert!(matches!(discretize_lane(&lane, 0.25), Err((1, _))));
    }
}
