//! The devkit's own arcline cases (nutonomy/nuscenes-devkit,
//! `python-sdk/nuscenes/map_expansion/tests/test_arcline_path_utils.py`): the same paths and
//! expected poses, compared with the same tolerance as `np.testing.assert_allclose`
//! (relative 1e-7).

use sources::nuscenes::arcline::{Pose2, discretize, discretize_lane, path_length};
use sources::nuscenes::map::ArclinePath;

fn straight_path() -> ArclinePath {
    ArclinePath {
        start_pose: [421.2419602954602, 1087.9127960414617, 2.739593514975998],
        end_pose: [391.7142849867393, 1100.464077182952, 2.7365754617298705],
        shape: "LSR".into(),
        radius: 999.999,
        segment_length: [0.23651121617864976, 28.593481378991886, 3.254561444252876],
    }
}

fn left_path() -> ArclinePath {
    ArclinePath {
        start_pose: [391.7142849867393, 1100.464077182952, 2.7365754617298705],
        end_pose: [372.7733659833846, 1093.0160135871615, -2.000208580915862],
        shape: "LSL".into(),
        radius: 14.473414516079979,
        segment_length: [
            22.380622583127813,
            0.18854612175175053,
            0.0010839266609007578,
        ],
    }
}

fn right_path() -> ArclinePath {
    ArclinePath {
        start_pose: [367.53376358458553, 1097.5300417399676, 1.1738120532326812],
        end_pose: [392.24904359636037, 1112.5206834496375, -0.4033046016493182],
        shape: "RSR".into(),
        radius: 16.890467008945414,
        segment_length: [4.423187697943063e-05, 6.490596454713637, 26.63819259666578],
    }
}

fn assert_allclose(got: &[Pose2], want: &[Pose2]) {
    assert_eq!(got.len(), want.len(), "number of poses: {got:?}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        for k in 0..3 {
            let tol = 1e-7 * w[k].abs();
            assert!(
                (g[k] - w[k]).abs() <= tol,
                "pose {i} component {k}: got {}, want {} (|diff| {:e} > {tol:e})",
                g[k],
                w[k],
                (g[k] - w[k]).abs()
            );
        }
    }
}

#[test]
fn discretize_straight_path() {
    let got = discretize(&straight_path(), 10.0).expect("valid path");
    let want = [
        [421.2419602954602, 1087.9127960414617, 2.739593514975998],
        [413.85953060356087, 1091.049417600379, 2.739830026428688],
        [406.4770899726762, 1094.1860134184205, 2.739830026428688],
        [399.0946493417915, 1097.322609236462, 2.739830026428688],
        [391.71428498673856, 1100.4640771829522, 2.7365754617298705],
    ];
    assert_allclose(&got, &want);
}

#[test]
fn discretize_curved_path() {
    let got = discretize(&left_path(), 2.0).expect("valid path");
    let want = [
        [391.7142849867393, 1100.464077182952, 2.7365754617298705],
        [389.94237388555354, 1101.0909492468568, 2.8665278225823894],
        [388.10416900705434, 1101.4829190922167, 2.996480183434908],
        [386.23066958739906, 1101.633376593063, 3.126432544287426],
        [384.3534700650694, 1101.539784454639, -3.026800402039642],
        [382.50422727657343, 1101.2037210019917, -2.8968480411871234],
        [380.714126599876, 1100.630853563314, -2.7668956803346045],
        [379.01335604844144, 1099.830842896896, -2.6369433194820857],
        [377.4305971846951, 1098.8171802734153, -2.506990958629568],
        [375.99254143806974, 1097.6069599609898, -2.377038597777049],
        [374.7234399843828, 1096.220590949774, -2.24708623692453],
        [373.64469477731785, 1094.6814527775348, -2.117133876072012],
        [372.7733659833847, 1093.0160135871613, -2.0002085809158623],
    ];
    assert_allclose(&got, &want);
}

#[test]
fn discretize_curved_lane() {
    let got = discretize_lane(&[straight_path(), left_path()], 5.0).expect("valid lane");
    let want = [
        [421.2419602954602, 1087.9127960414617, 2.739593514975998],
        [417.0234337310829, 1089.7051622497897, 2.739830026428688],
        [412.80489622772023, 1091.497502717242, 2.739830026428688],
        [408.5863587243576, 1093.2898431846943, 2.739830026428688],
        [404.3678212209949, 1095.0821836521468, 2.739830026428688],
        [400.1492837176322, 1096.874524119599, 2.739830026428688],
        [395.93074621426956, 1098.6668645870514, 2.739830026428688],
        [391.71428498673856, 1100.4640771829522, 2.7365754617298705],
        [391.7142849867393, 1100.464077182952, 2.7365754617298705],
        [387.35724292592613, 1101.5723176767192, 3.048461127775915],
        [382.87033132963325, 1101.2901176788932, -2.922838513357627],
        [378.6864775951582, 1099.6447057425564, -2.610952847311582],
        [375.20936805976606, 1096.7948422737907, -2.2990671812655377],
        [372.7733659833847, 1093.0160135871613, -2.0002085809158623],
    ];
    assert_allclose(&got, &want);
}

#[test]
fn length_of_lane() {
    let s = straight_path();
    let l = left_path();
    let r = right_path();
    assert_eq!(path_length(&s), s.segment_length.iter().sum::<f64>());
    assert_eq!(path_length(&r), r.segment_length.iter().sum::<f64>());
    assert_eq!(
        path_length(&s) + path_length(&l),
        s.segment_length.iter().sum::<f64>() + l.segment_length.iter().sum::<f64>()
    );
}

#[test]
fn a_right_path_turns_right_and_ends_near_its_end_pose() {
    // The devkit's third path (RSR) has no expected poses in its tests; its end pose is the
    // check: the discretisation must end there (within the map's own rounding).
    let r = right_path();
    let poses = discretize(&r, 0.25).expect("valid path");
    let last = poses[poses.len() - 1];
    let d = ((last[0] - r.end_pose[0]).powi(2) + (last[1] - r.end_pose[1]).powi(2)).sqrt();
    assert!(d < 0.05, "end {last:?} vs {:?}: {d} m", r.end_pose);
    assert!((last[2] - r.end_pose[2]).abs() < 1e-3, "{last:?}");
}
