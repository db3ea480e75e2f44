//! The report written from a tiny evaluation: files, tables, pictures and the headline.

use eval::per_sample::evaluate_per_sample;
use eval::{EvalOptions, Protocol, evaluate};
use geom::{Pinhole, Roi};
use image::RgbImage;
use scene::{Centerline, LaneGraph, Object, Scene};

use super::*;

fn lane(x: f64) -> Centerline {
    Centerline {
        points: vec![[x, 5.0], [x, 20.0], [x, 40.0]],
        score: Some(0.9),
    }
}

fn scene(token: &str, xs: &[f64], car: bool) -> Scene {
    Scene {
        token: token.into(),
        lanes: LaneGraph {
            lanes: xs.iter().map(|&x| lane(x)).collect(),
            edges: vec![],
            association: None,
        },
        objects: if car {
            vec![Object {
                class: "car".into(),
                center: [3.0, 15.0],
                length: 4.5,
                width: 1.9,
                yaw: 1.5,
                score: Some(0.8),
            }]
        } else {
            vec![]
        },
        visibility: None,
        semantic: None,
    }
}

fn camera() -> Pinhole {
    Pinhole {
        fx: 320.0,
        fy: 320.0,
        cx: 200.0,
        cy: 112.0,
        width: 400,
        height: 224,
    }
}

#[test]
fn a_report_has_its_tables_pictures_and_the_headline_numbers() {
    let gt = vec![
        scene("good <1>", &[-2.0, 2.0], true),
        scene("bad", &[-6.0, 0.0, 6.0], true),
        scene("empty", &[], false),
    ];
    let pred = vec![
        scene("good <1>", &[-2.0, 2.0], true),
        scene("bad", &[-8.0], false),
        scene("empty", &[1.0], false),
    ];
    let protocol = Protocol::stsu_v1();
    let opts = EvalOptions::default();
    let stsu = evaluate(&gt, &pred, &[], &protocol, &opts).expect("stsu");
    let ol_protocol = Protocol::resolve("openlane-v2").expect("openlane");
    let ol = evaluate(&gt, &pred, &[], &ol_protocol, &opts).expect("openlane");
    let per = evaluate_per_sample(&gt, &pred, &[], &protocol, &opts).expect("per sample");
    let ranking = rank_samples(&per, 10);
    assert_eq!(ranking.best, vec![0]);
    assert_eq!(ranking.worst, vec![1]);
    assert_eq!(ranking.unranked, vec![2]);
    let paper = PaperNumbers::stsu_iccv2021();
    let view = |i: usize, with_camera: bool| SampleView {
        metrics: &per[i],
        gt: &gt[i],
        pred: Some(&pred[i]),
        visibility: None,
        camera: with_camera.then(|| CameraView {
            image: RgbImage::from_pixel(400, 224, image::Rgb([90, 90, 90])),
            camera: camera(),
            ground: Ground::level(1.5),
        }),
        semantic: None,
    };
    let page = ReportPage {
        title: "test report".into(),
        about: vec![("model".into(), "none & nothing".into())],
        notes: vec!["an untrained model".into()],
        our_dataset: "three hand-made scenes".into(),
        stsu: Some(&stsu),
        openlane: Some(&ol),
        paper: &paper,
        per_sample: &per,
        ranking: &ranking,
        sections: vec![
            SampleSection {
                title: "Best".into(),
                samples: vec![view(0, true)],
            },
            SampleSection {
                title: "Worst".into(),
                samples: vec![view(1, false)],
            },
        ],
        roi: Roi::default(),
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let files = write_report(dir.path(), &page).expect("report");
    assert_eq!(files.index, dir.path().join("index.html"));
    // Camera + GT + prediction for the first, BEV only for the second.
    assert_eq!(
        files.pictures,
        vec![
            "img/sample-00000-camera.jpg",
            "img/sample-00000-gt.png",
            "img/sample-00000-pred.png",
            "img/sample-00001-gt.png",
            "img/sample-00001-pred.png"
        ]
    );
    for p in &files.pictures {
        let img = image::open(dir.path().join(p)).expect("a picture that decodes");
        assert!(img.width() > 0, "{p}");
    }
    let html = std::fs::read_to_string(&files.index).expect("index.html");
    assert!(html.starts_with("<!doctype html>"));
    for id in [
        "lanes-table",
        "curves",
        "connectivity-table",
        "tp-breakdown",
        "objects-table",
        "instances-table",
        "openlane-table",
        "samples-table",
        "legend",
    ] {
        assert!(html.contains(&format!("id=\"{id}\"")), "{id} missing");
    }
    // Every picture is linked by its relative path, and nothing else is loaded.
    assert_eq!(html.matches("<img ").count(), files.pictures.len());
    for p in &files.pictures {
        assert!(html.contains(&format!("src=\"{p}\"")), "{p} not linked");
    }
    let svg_ns = html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count();
    assert_eq!(
        html.matches("http").count(),
        svg_ns,
        "only the SVG namespace"
    );
    assert!(!html.contains("<script"));
    // Text is escaped.
    assert!(html.contains("good &lt;1&gt;") && !html.contains("good <1>"));
    assert!(html.contains("none &amp; nothing"));
    // The paper's numbers are there and labelled as theirs.
    assert!(html.contains("paper Table 1: Ours (Large + Split Log)"));
    assert!(html.contains("<td>60.7</td>") && html.contains("<td>38.9</td>"));
    assert!(html.contains("nuScenes val"));
    // The headline numbers are the report's, formatted as the page shows them.
    let heads = headline(Some(&stsu), Some(&ol));
    let names: Vec<&str> = heads.iter().map(|h| h.name).collect();
    assert_eq!(
        names,
        [
            "M-Pre",
            "M-Rec",
            "M-F",
            "Detect",
            "C-IoU",
            "C-IoU strict",
            "mIoU",
            "DET_l",
            "TOP_ll"
        ]
    );
    let lanes = stsu.lanes.as_ref().expect("lanes");
    assert_eq!(heads[2].value, pct(lanes.m_f));
    for h in &heads {
        assert!(
            html.contains(&format!("<div class=\"v\">{}</div>", h.value)),
            "{} = {} not on the page",
            h.name,
            h.value
        );
    }
    // Per-sample lines: the good sample is perfect.
    assert!(html.contains(&format!("<b>M-F {}</b>", pct(per[0].m_f.expect("m_f")))));
}

#[test]
fn an_empty_ranking_writes_a_page_without_pictures() {
    let paper = PaperNumbers::stsu_iccv2021();
    let ranking = rank_samples(&[], 5);
    let page = ReportPage {
        title: "empty".into(),
        about: vec![],
        notes: vec![],
        our_dataset: "nothing".into(),
        stsu: None,
        openlane: None,
        paper: &paper,
        per_sample: &[],
        ranking: &ranking,
        sections: vec![],
        roi: Roi::default(),
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let files = write_report(&dir.path().join("sub"), &page).expect("report");
    assert!(files.pictures.is_empty());
    let html = std::fs::read_to_string(files.index).expect("index");
    assert!(html.contains("No sample drawn."));
}
