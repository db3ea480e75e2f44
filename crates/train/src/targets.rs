//! [`SampleTargets`]: one sample's ground truth in the network's units.

use geom::{BevBox, Roi};
use model::BoxParams;
use scene::{ClassList, Scene};

/// Why a ground-truth scene cannot be turned into training targets.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TargetError {
    /// A lane has another number of control points than the model predicts.
    #[error(
        "scene {token:?}: lane {lane} has {found} control points, expected {expected} (the model's num_control_points)"
    )]
    ControlPoints {
        /// The scene's token.
        token: String,
        /// The lane's index in the scene.
        lane: usize,
        /// Its number of control points.
        found: usize,
        /// The model's number of control points.
        expected: usize,
    },
    /// An object's class is not in the model's class list.
    #[error(
        "scene {token:?}: object {object} has class {class:?}, which is not in the model's class list [{known}]"
    )]
    UnknownClass {
        /// The scene's token.
        token: String,
        /// The object's index in the scene.
        object: usize,
        /// Its class name.
        class: String,
        /// The model's classes, comma separated.
        known: String,
    },
    /// An edge names a lane that does not exist, or a lane itself.
    #[error(
        "scene {token:?}: edge {edge} is [{from}, {to}], expected two different lane indices below {lanes}"
    )]
    BadEdge {
        /// The scene's token.
        token: String,
        /// The edge's index in `edges`.
        edge: usize,
        /// Its first lane.
        from: usize,
        /// Its second lane.
        to: usize,
        /// The number of lanes.
        lanes: usize,
    },
    /// A coordinate or size is NaN or infinite.
    #[error("scene {token:?}: {field} is {value}, expected a finite number")]
    NonFinite {
        /// The scene's token.
        token: String,
        /// Which value, e.g. `lane 2 point 1` or `object 0 length`.
        field: String,
        /// The value.
        value: f64,
    },
    /// Hand-built targets whose parts disagree with each other or with the model
    /// ([`SampleTargets::check`]).
    #[error("targets: {0}")]
    Inconsistent(String),
}

/// One sample's training targets in the network's normalised coordinates (the same as
/// [`model::LaneOutput::control`] and [`model::ObjectOutput::boxes`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SampleTargets {
    /// Per GT lane, the `R` control points `(u, v)` ([`Roi::to_normalised`]), start first.
    pub lane_control: Vec<Vec<[f32; 2]>>,
    /// `n x n`: `[i][j]` is true iff lane `j` follows lane `i` (edge `i -> j`); the
    /// diagonal is false.
    pub incidence: Vec<Vec<bool>>,
    /// Per GT object, its class index in the model's class list.
    pub object_classes: Vec<usize>,
    /// Per GT object, [`BoxParams::to_array`]: `[u, v, length, width, yaw]`, sides over the
    /// ROI's x extent, yaw in `[0, pi)`.
    pub object_boxes: Vec<[f32; 5]>,
}

impl SampleTargets {
    /// The targets of a ground-truth scene in metres.
    ///
    /// Control points are normalised by `roi` (not clipped: the dataset's fits already
    /// are); the incidence comes from the scene's edges; each object becomes a [`BevBox`]
    /// (a width above the length swaps the two and turns the yaw by `pi / 2`, the network's
    /// long-side convention) and then [`BoxParams::from_metres`].
    ///
    /// # Errors
    /// [`TargetError::ControlPoints`] naming the first lane without `num_control` points,
    /// [`TargetError::UnknownClass`] naming an object's class missing from `classes`,
    /// [`TargetError::BadEdge`] for an edge outside the lanes or a self-edge,
    /// [`TargetError::NonFinite`] for a NaN or infinite value.
    pub fn from_scene(
        scene: &Scene,
        roi: &Roi,
        classes: &ClassList,
        num_control: usize,
    ) -> Result<Self, TargetError> {
        let token = || scene.token.clone();
        let finite = |field: &dyn Fn() -> String, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(TargetError::NonFinite {
                    token: token(),
                    field: field(),
                    value,
                })
            }
        };
        let graph = &scene.lanes;
        let n = graph.len();
        let mut lane_control = Vec::with_capacity(n);
        for (lane, centerline) in graph.lanes.iter().enumerate() {
            if centerline.points.len() != num_control {
                return Err(TargetError::ControlPoints {
                    token: token(),
                    lane,
                    found: centerline.points.len(),
                    expected: num_control,
                });
            }
            let mut points = Vec::with_capacity(num_control);
            for (k, p) in centerline.points.iter().enumerate() {
                for (axis, &v) in ["x", "z"].iter().zip(p) {
                    finite(&|| format!("lane {lane} point {k} {axis}"), v)?;
                }
                let [u, v] = roi.to_normalised(*p);
                points.push([u as f32, v as f32]);
            }
            lane_control.push(points);
        }
        let mut incidence = vec![vec![false; n]; n];
        for (edge, &[from, to]) in graph.edges.iter().enumerate() {
            if from >= n || to >= n || from == to {
                return Err(TargetError::BadEdge {
                    token: token(),
                    edge,
                    from,
                    to,
                    lanes: n,
                });
            }
            incidence[from][to] = true;
        }
        let mut object_classes = Vec::with_capacity(scene.objects.len());
        let mut object_boxes = Vec::with_capacity(scene.objects.len());
        for (object, o) in scene.objects.iter().enumerate() {
            let class = classes
                .index_of(&o.class)
                .ok_or_else(|| TargetError::UnknownClass {
                    token: token(),
                    object,
                    class: o.class.clone(),
                    known: classes.names().join(", "),
                })?;
            for (field, v) in [
                ("center x", o.center[0]),
                ("center z", o.center[1]),
                ("length", o.length),
                ("width", o.width),
                ("yaw", o.yaw),
            ] {
                finite(&|| format!("object {object} {field}"), v)?;
            }
            let b = BevBox::new(o.center, o.length, o.width, o.yaw);
            object_classes.push(class);
            object_boxes.push(BoxParams::from_metres(&b, roi).to_array().map(|v| v as f32));
        }
        Ok(SampleTargets {
            lane_control,
            incidence,
            object_classes,
            object_boxes,
        })
    }

    /// The number of GT lanes.
    pub fn num_lanes(&self) -> usize {
        self.lane_control.len()
    }

    /// The number of GT objects.
    pub fn num_objects(&self) -> usize {
        self.object_classes.len()
    }

    /// The number of edges (true entries of the incidence).
    pub fn num_edges(&self) -> usize {
        self.incidence
            .iter()
            .map(|row| row.iter().filter(|&&e| e).count())
            .sum()
    }

    /// Checks that hand-built or deserialised targets fit a model with `num_control`
    /// control points and `num_classes` object classes (the no-object class excluded):
    /// the matcher and the criterion assume it.
    ///
    /// # Errors
    /// [`TargetError::Inconsistent`] naming the first mismatch.
    pub fn check(&self, num_control: usize, num_classes: usize) -> Result<(), TargetError> {
        let bad = |msg: String| Err(TargetError::Inconsistent(msg));
        let n = self.num_lanes();
        if let Some(i) = self
            .lane_control
            .iter()
            .position(|l| l.len() != num_control)
        {
            return bad(format!(
                "lane {i} has {} control points, the model predicts {num_control}",
                self.lane_control[i].len()
            ));
        }
        if self.incidence.len() != n || self.incidence.iter().any(|row| row.len() != n) {
            return bad(format!("the incidence is not {n} x {n}"));
        }
        if let Some(i) = (0..n).find(|&i| self.incidence[i][i]) {
            return bad(format!("lane {i} follows itself"));
        }
        if self.object_boxes.len() != self.object_classes.len() {
            return bad(format!(
                "{} object classes but {} boxes",
                self.object_classes.len(),
                self.object_boxes.len()
            ));
        }
        if let Some(i) = self.object_classes.iter().position(|&c| c >= num_classes) {
            return bad(format!(
                "object {i} has class index {}, the model has {num_classes} classes",
                self.object_classes[i]
            ));
        }
        let coords = self.lane_control.iter().flatten().flatten();
        if coords
            .chain(self.object_boxes.iter().flatten())
            .any(|v| !v.is_finite())
        {
            return bad("a coordinate is not finite".to_owned());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scene::{Centerline, Object};

    fn scene() -> Scene {
        let mut s = Scene::new("t0");
        let lane = |pts: &[[f64; 2]]| Centerline {
            points: pts.to_vec(),
            score: None,
        };
        s.lanes.lanes = vec![
            lane(&[[-25.0, 50.0], [0.0, 25.5], [25.0, 1.0]]),
            lane(&[[0.0, 1.0], [0.0, 10.0], [0.0, 20.0]]),
        ];
        s.lanes.edges = vec![[1, 0]];
        s.objects = vec![Object {
            class: "truck".into(),
            center: [5.0, 25.5],
            // Wider than long: stored as given, the target takes the long side.
            length: 2.0,
            width: 10.0,
            yaw: 0.25,
            score: None,
        }];
        s
    }

    #[test]
    fn hand_values() {
        let roi = Roi::default();
        let t = SampleTargets::from_scene(&scene(), &roi, &ClassList::paper(), 3).expect("ok");
        assert_eq!(t.num_lanes(), 2);
        assert_eq!(t.num_objects(), 1);
        assert_eq!(t.lane_control[0], vec![[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]]);
        assert_eq!(t.incidence, vec![vec![false, false], vec![true, false]]);
        assert_eq!(t.num_edges(), 1);
        assert_eq!(t.object_classes, vec![1]);
        let b = t.object_boxes[0];
        let expected = [0.6, 0.5, 0.2, 0.04, 0.25 + std::f32::consts::FRAC_PI_2];
        for (a, e) in b.iter().zip(expected) {
            assert!((a - e).abs() < 1e-6, "{b:?}");
        }
        assert_eq!(t.check(3, 6), Ok(()));
        assert!(matches!(t.check(4, 6), Err(TargetError::Inconsistent(m)) if m.contains("lane 0")));
        assert!(
            matches!(t.check(3, 1), Err(TargetError::Inconsistent(m)) if m.contains("object 0"))
        );
    }

    #[test]
    fn errors_name_the_record() {
        let roi = Roi::default();
        let classes = ClassList::paper();
        let err = SampleTargets::from_scene(&scene(), &roi, &classes, 4).expect_err("R");
        assert_eq!(
            err.to_string(),
            "scene \"t0\": lane 0 has 3 control points, expected 4 (the model's num_control_points)"
        );
        let mut s = scene();
        s.objects[0].class = "tram".into();
        let err = SampleTargets::from_scene(&s, &roi, &classes, 3).expect_err("class");
        assert!(
            err.to_string().contains("object 0 has class \"tram\""),
            "{err}"
        );
        let mut s = scene();
        s.lanes.edges.push([0, 2]);
        let err = SampleTargets::from_scene(&s, &roi, &classes, 3).expect_err("edge");
        assert!(err.to_string().contains("edge 1 is [0, 2]"), "{err}");
        let mut s = scene();
        s.lanes.lanes[1].points[2][1] = f64::NAN;
        let err = SampleTargets::from_scene(&s, &roi, &classes, 3).expect_err("nan");
        assert!(err.to_string().contains("lane 1 point 2 z is NaN"), "{err}");
    }

    #[test]
    fn empty_scene_gives_empty_targets() {
        let t =
            SampleTargets::from_scene(&Scene::new("e"), &Roi::default(), &ClassList::paper(), 3)
                .expect("ok");
        assert_eq!(t, SampleTargets::default());
    }
}
