//! `bevgraph predict` end to end with a tiny-preset checkpoint: a synthetic dataset in,
//! prediction scenes out (scored by `bevgraph eval`), pictures, `--images` with `--camera`,
//! and errors that name the file.

use crate::common::{bevgraph, eval_all, ok, predict_all_args, s, tiny_checkpoint};
use std::path::Path;

use burn::prelude::*;
use model::StsuConfig;
use model::refine::RefineConfig;
use scene::{ClassList, ReadOptions, SemanticMap};

/// A width-8 refinement net (random weights) for the tiny preset in `dir`.
fn tiny_refine(dir: &Path, cfg: &RefineConfig) {
    let device = Device::flex();
    device.seed(5);
    model::refine::save(dir, &cfg.init(&device), cfg).expect("save the refinement net");
}

/// `bevgraph predict` of checkpoint `ck` on every sample of the dataset `ds` into `out`.
fn predict_all(ck: &Path, ds: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    bevgraph(&predict_all_args(ck, ds, out, extra))
}

/// A 2-sample synthetic dataset in `dir`.
fn synth(dir: &Path) {
    ok(bevgraph(&[
        "synth",
        "--out",
        s(dir),
        "--samples",
        "2",
        "--size",
        "160x90",
        "--threads",
        "1",
    ]));
}

#[test]
fn dataset_in_scored_predictions_out() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds, pred, viz) = (
        tmp.path().join("ck"),
        tmp.path().join("ds"),
        tmp.path().join("pred.jsonl"),
        tmp.path().join("viz"),
    );
    tiny_checkpoint(&ck);
    synth(&ds);
    let run = ok(predict_all(
        &ck,
        &ds,
        &pred,
        &["--batch", "1", "--viz", s(&viz)],
    ));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("predicted 2 scenes"), "{stdout}");
    assert!(stdout.contains("images/s"), "{stdout}");

    let dataset = dataset::Dataset::open(&ds).expect("open the dataset");
    let read = scene::read_scenes(&pred, &ReadOptions::prediction(&dataset.classes))
        .expect("valid prediction scenes");
    let tokens: Vec<&str> = read.scenes.iter().map(|s| s.token.as_str()).collect();
    let expected: Vec<&str> = dataset.samples.iter().map(|r| r.token.as_str()).collect();
    assert_eq!(tokens, expected);
    for t in &tokens {
        let png = viz.join(format!("{t}.png"));
        let img = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        assert!(img.width() > 160 && img.height() >= 90, "{}", png.display());
    }

    ok(eval_all(&ds, &pred, &[]));
}

#[test]
fn image_files_with_a_camera_and_errors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds, pred) = (
        tmp.path().join("ck"),
        tmp.path().join("ds"),
        tmp.path().join("pred.jsonl"),
    );
    tiny_checkpoint(&ck);
    synth(&ds);
    let dataset = dataset::Dataset::open(&ds).expect("open the dataset");
    let record = &dataset.samples[0];
    let image = dataset.image_path(record);
    let k = record.camera;
    let camera = format!(
        "{},{},{},{},{}",
        k.fx, k.fy, k.cx, k.cy, record.camera_height
    );
    let run = ok(bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&image),
        "--camera",
        &camera,
        "--out",
        s(&pred),
    ]));
    assert!(String::from_utf8_lossy(&run.stdout).contains("predicted 1 scene "));
    let read = scene::read_scenes(&pred, &ReadOptions::prediction(&ClassList::paper()))
        .expect("valid prediction scenes");
    let stem = image.file_stem().expect("stem").to_string_lossy();
    assert_eq!(read.scenes.len(), 1);
    assert_eq!(read.scenes[0].token, stem);

    // A missing image: exit 1, the file named, nothing written.
    let missing = tmp.path().join("no-such-image.jpg");
    let other = tmp.path().join("other.jsonl");
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&missing),
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no-such-image.jpg"), "{stderr}");
    assert!(!other.exists());

    // An unreadable image names the file.
    let broken = tmp.path().join("broken.png");
    std::fs::write(&broken, b"not a png").expect("write");
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&broken),
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("broken.png"), "{stderr}");

    // A missing checkpoint names the directory.
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&tmp.path().join("no-ck")),
        "--images",
        s(&image),
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("no-ck"));

    // Bad --camera syntax is a command-line error.
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&image),
        "--camera",
        "1,2,3",
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&run.stderr).contains("fx,fy,cx,cy"));
}

#[test]
fn calib_file_gives_each_image_its_camera() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds) = (tmp.path().join("ck"), tmp.path().join("ds"));
    tiny_checkpoint(&ck);
    synth(&ds);
    let dataset = dataset::Dataset::open(&ds).expect("open the dataset");
    let images: Vec<_> = dataset
        .samples
        .iter()
        .map(|r| dataset.image_path(r))
        .collect();
    let name = |i: usize| {
        images[i]
            .file_name()
            .expect("file name")
            .to_string_lossy()
            .into_owned()
    };
    let k = dataset.samples[0].camera;
    // The first image by file name, at half its resolution (scaled back up); the second
    // from the default entry, left-hand traffic.
    let calib = tmp.path().join("calib.json");
    std::fs::write(
        &calib,
        format!(
            r#"{{"{}": {{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "width": {}, "height": {},
                        "camera_height": 1.6}},
                "default": {{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "left_hand_traffic": true}}}}"#,
            name(0),
            k.fx / 2.0,
            k.fy / 2.0,
            k.cx / 2.0,
            k.cy / 2.0,
            k.width / 2,
            k.height / 2,
            k.fx,
            k.fy,
            k.cx,
            k.cy
        ),
    )
    .expect("write");
    let pred = tmp.path().join("pred.jsonl");
    let mut args = vec!["predict", "--checkpoint", s(&ck), "--calib", s(&calib)];
    args.push("--images");
    args.extend(images.iter().map(|p| s(p)));
    args.extend(["--out", s(&pred)]);
    ok(bevgraph(&args));
    let read = scene::read_scenes(&pred, &ReadOptions::prediction(&ClassList::paper()))
        .expect("valid prediction scenes");
    assert_eq!(read.scenes.len(), 2);

    // The first image's camera, given at half size with its size, is the full-size camera:
    // the same scene as with --camera at full size.
    let same = tmp.path().join("same.jsonl");
    let camera = format!("{},{},{},{},1.6", k.fx, k.fy, k.cx, k.cy);
    ok(bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&images[0]),
        "--camera",
        &camera,
        "--out",
        s(&same),
    ]));
    let first_line = |p: &Path| {
        std::fs::read_to_string(p)
            .expect("read")
            .lines()
            .next()
            .expect("a scene")
            .to_owned()
    };
    assert_eq!(first_line(&pred), first_line(&same));
    // ... and with another camera height the scene changes (the BEV encoding sees it).
    let camera = format!("{},{},{},{},1.2", k.fx, k.fy, k.cx, k.cy);
    ok(bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&images[0]),
        "--camera",
        &camera,
        "--out",
        s(&same),
    ]));
    assert_ne!(first_line(&pred), first_line(&same));

    // A bad entry names the file, the line and the field; nothing is written.
    let jsonl = tmp.path().join("calib.jsonl");
    std::fs::write(
        &jsonl,
        format!(
            "{{\"image\": \"{}\", \"fx\": {}, \"fy\": {}, \"cx\": {}, \"cy\": {}, \"camera_height\": 1.6}}\n\
             {{\"image\": \"{}\", \"fx\": -1, \"fy\": 1, \"cx\": 0, \"cy\": 0}}\n",
            name(0),
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            name(1)
        ),
    )
    .expect("write");
    let other = tmp.path().join("other.jsonl");
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&images[0]),
        "--calib",
        s(&jsonl),
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("calib.jsonl line 2: field \"fx\": expected a positive number"),
        "{stderr}"
    );
    assert!(!other.exists());

    // An image the file does not cover.
    std::fs::write(
        &jsonl,
        format!(
            "{{\"image\": \"{}\", \"fx\": 1, \"fy\": 1, \"cx\": 0, \"cy\": 0}}\n",
            name(0)
        ),
    )
    .expect("write");
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&images[1]),
        "--calib",
        s(&jsonl),
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("no camera for the image") && stderr.contains(&name(1)),
        "{stderr}"
    );

    // --calib and --camera exclude each other.
    let run = bevgraph(&[
        "predict",
        "--checkpoint",
        s(&ck),
        "--images",
        s(&images[0]),
        "--calib",
        s(&calib),
        "--camera",
        "1,1,0,0",
        "--out",
        s(&other),
    ]);
    assert_eq!(run.status.code(), Some(2));
}

#[test]
fn the_refinement_net_writes_semantic_maps() {
    let tmp = tempfile::tempdir().expect("tempdir");
    // The layout of `bevgraph train --stage refine`: RUN/best and RUN/refine/last.
    let (run, ds) = (tmp.path().join("run"), tmp.path().join("ds"));
    let ck = run.join("best");
    tiny_checkpoint(&ck);
    let refine_cfg = RefineConfig::tiny().with_min_score(0.0);
    tiny_refine(&run.join("refine/last"), &refine_cfg);
    synth(&ds);
    let dataset = dataset::Dataset::open(&ds).expect("open the dataset");
    let predict = |out: &Path, extra: &[&str]| predict_all(&ck, &ds, out, extra);
    let pred = tmp.path().join("pred.jsonl");
    let pictures = tmp.path().join("pictures");
    let out = ok(predict(&pred, &["--viz", s(&pictures)]));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("refine/last (semantic maps"), "{stderr}");
    assert_eq!(std::fs::read_dir(&pictures).expect("pictures").count(), 2);
    let read = scene::read_scenes(&pred, &ReadOptions::prediction(&dataset.classes))
        .expect("valid prediction scenes, maps included");
    assert_eq!(read.scenes.len(), 2);
    let plane = 196 * 200;
    for sc in &read.scenes {
        let r = sc.semantic.as_ref().expect("a semantic map");
        assert_eq!(r.path, format!("pred.semantic/{}.png", sc.token));
        assert_eq!(r.classes, StsuConfig::tiny().classes);
        let map = SemanticMap::read(r, &pred).expect("decode the map");
        // C planes of a softmax over C + 1 classes: per cell they sum to at most 1.
        for cell in 0..plane {
            let sum: f64 = (0..r.classes.len())
                .map(|k| SemanticMap::probability(map.plane(k).expect("plane")[cell]))
                .sum();
            assert!(sum <= 1.0 + 1e-4, "cell {cell}: {sum}");
        }
        assert!(map.plane(0).expect("plane").iter().any(|&v| v > 0));
    }

    // --no-refine: no maps.
    let plain = tmp.path().join("plain.jsonl");
    ok(predict(&plain, &["--no-refine"]));
    let read = scene::read_scenes(&plain, &ReadOptions::prediction(&dataset.classes))
        .expect("valid prediction scenes");
    assert!(read.scenes.iter().all(|s| s.semantic.is_none()));
    assert!(!tmp.path().join("plain.semantic").exists());

    // eval scores the maps beside the raw boxes, in the table and the report.
    let report = tmp.path().join("report");
    let run = ok(eval_all(&ds, &pred, &["--report", s(&report)]));
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(table.contains("\nrefined "), "{table}");
    let html = std::fs::read_to_string(report.join("index.html")).expect("the report");
    assert!(
        html.contains("refinement net&#39;s semantic map"),
        "no refined row"
    );
    assert!(html.contains("mIoU refined"));

    // viz draws the map under the boxes: the pictures with and without it differ.
    let (with, without) = (tmp.path().join("viz"), tmp.path().join("viz-plain"));
    for (scenes, out) in [(&pred, &with), (&plain, &without)] {
        ok(bevgraph(&[
            "viz",
            "--scenes",
            s(scenes),
            "--dataset",
            s(&ds),
            "--out",
            s(out),
        ]));
    }
    let token = &read.scenes[0].token;
    let a = image::open(with.join(format!("{token}.png")))
        .expect("picture")
        .to_rgb8();
    let b = image::open(without.join(format!("{token}.png")))
        .expect("picture")
        .to_rgb8();
    assert_eq!(a.dimensions(), b.dimensions());
    assert_ne!(a.as_raw(), b.as_raw());

    // --refine DIR with a net of another network: the error names both.
    let other = tmp.path().join("other-refine");
    tiny_refine(
        &other,
        &RefineConfig {
            num_classes: 3,
            ..refine_cfg.clone()
        },
    );
    let bad = predict(&tmp.path().join("bad.jsonl"), &["--refine", s(&other)]);
    assert_eq!(bad.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("other-refine: the refinement net does not fit the checkpoint")
            && stderr.contains("num_classes is 3, the network's is 6"),
        "{stderr}"
    );
    assert!(!tmp.path().join("bad.jsonl").exists());
}
