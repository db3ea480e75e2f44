//! `bevgraph synth` end to end on tiny datasets: the files it writes (with `--preview`),
//! determinism across runs and thread counts, and refusing to overwrite a dataset.

use crate::common::{bevgraph, ok, s, tree};
use std::path::Path;
use std::process::{Command, Output};

/// Runs `bevgraph synth` into `out` (3 samples, seed 5, 200 x 112) with previews in
/// `out/preview`.
fn synth(out: &Path, threads: usize) -> Output {
    let preview = out.join("preview");
    Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(["synth", "--out"])
        .arg(out)
        .args(["--samples", "3", "--seed", "5", "--size", "200x112"])
        .args(["--threads", &threads.to_string(), "--preview"])
        .arg(&preview)
        .env_remove("RUST_LOG")
        .output()
        .expect("run bevgraph")
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn writes_the_dataset_and_the_previews() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = ok(synth(tmp.path(), 1));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("wrote 3 samples"), "{stdout}");
    assert!(stdout.contains("wrote 3 previews and grid.png"), "{stdout}");

    assert!(tmp.path().join("dataset.json").is_file());
    let samples = std::fs::read_to_string(tmp.path().join("samples.jsonl")).expect("samples");
    assert_eq!(samples.lines().count(), 3);
    let tokens: Vec<String> = (0..3).map(|i| format!("synth-00000005-{i:06}")).collect();
    let with = |ext: &str| {
        tokens
            .iter()
            .map(|t| format!("{t}.{ext}"))
            .collect::<Vec<_>>()
    };
    assert_eq!(names_in(&tmp.path().join("images")), with("jpg"));
    assert_eq!(names_in(&tmp.path().join("masks")), with("png"));
    let mut previews = with("png");
    previews.push("grid.png".into());
    previews.sort();
    assert_eq!(names_in(&tmp.path().join("preview")), previews);

    // A preview: the camera image (200 x 112, scaled to the BEV's 400 rows) beside the
    // 400 x 400 BEV.
    let first = tmp
        .path()
        .join("preview")
        .join(format!("{}.png", tokens[0]));
    let p = image::open(first).expect("decode");
    assert_eq!(p.height(), 400);
    assert_eq!(p.width(), 714 + viz::GAP + 400);
    let g = image::open(tmp.path().join("preview/grid.png")).expect("decode");
    assert!(g.width() > g.height(), "{} x {}", g.width(), g.height());
}

#[test]
fn same_command_same_bytes() {
    let (a, b) = (
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
    );
    ok(synth(a.path(), 1));
    ok(synth(b.path(), 1));
    let (ta, tb) = (tree(a.path()), tree(b.path()));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (path, bytes) in &ta {
        assert!(
            bytes == &tb[path],
            "{} differs between runs",
            path.display()
        );
    }
    assert!(ta.contains_key(Path::new("samples.jsonl")));
    assert!(ta.keys().filter(|p| p.starts_with("images")).count() == 3);
}

#[test]
fn thread_count_does_not_change_the_bytes() {
    let (one, two) = (
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
    );
    ok(synth(one.path(), 1));
    ok(synth(two.path(), 2));
    let (t1, t2) = (tree(one.path()), tree(two.path()));
    assert_eq!(t1.keys().collect::<Vec<_>>(), t2.keys().collect::<Vec<_>>());
    for (path, bytes) in &t1 {
        assert!(
            bytes == &t2[path],
            "{} differs between 1 and 2 threads",
            path.display()
        );
    }
}

#[test]
fn refuses_a_directory_that_holds_a_dataset_and_leaves_it_intact() {
    let tmp = tempfile::tempdir().expect("tempdir");
    ok(synth(tmp.path(), 1));
    let before = tree(tmp.path());
    let again = synth(tmp.path(), 2);
    assert_eq!(again.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("already holds a dataset") && stderr.contains("dataset.json"),
        "{stderr}"
    );
    assert!(
        stderr.contains(&tmp.path().display().to_string()),
        "{stderr}"
    );
    assert!(tree(tmp.path()) == before, "the dataset was changed");
}

/// `--rig av2`: Argoverse 2's front camera, a portrait image at half its native size by
/// default, its focal length and mounting height; the samples have their ground truth.
#[test]
fn a_real_cameras_rig() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("av2-like");
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&out),
        "--samples",
        "3",
        "--seed",
        "2",
        "--rig",
        "av2",
        "--threads",
        "1",
    ]));
    let ds = dataset::Dataset::open(&out).expect("a dataset");
    for r in &ds.samples {
        assert_eq!((r.camera.width, r.camera.height), (775, 1024));
        assert!((r.camera.fx / 888.02 - 1.0).abs() < 0.011, "{:?}", r.camera);
        assert!(
            (1.35..=1.45).contains(&r.camera_height),
            "{}",
            r.camera_height
        );
        let img = image::open(out.join(&r.image)).expect("the image");
        assert_eq!((img.width(), img.height()), (775, 1024));
    }
    assert!(ds.samples.iter().any(|r| !r.scene.lanes.is_empty()));
}
