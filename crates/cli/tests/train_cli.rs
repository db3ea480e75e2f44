//! `bevgraph train` end to end with the synth-tiny preset on a tiny synthetic dataset:
//! it trains (in pieces with --stop-at), logs, writes checkpoints that `bevgraph predict`
//! loads, resumes at the right step, and rejects bad configs and used run directories with
//! clear messages.

use std::path::Path;

use crate::common::{bevgraph, ok, s};

const TINY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/train/synth-tiny.toml"
);

fn synth(dir: &Path) {
    ok(bevgraph(&[
        "synth",
        "--out",
        s(dir),
        "--samples",
        "8",
        "--seed",
        "4",
        "--size",
        "200x112",
        "--split",
        "val=0.25",
        "--threads",
        "1",
    ]));
}

fn stdout(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `bevgraph train --resume` of the run in `run`, followed by `extra`; must succeed.
fn resume(data: &Path, run: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["train", "--data", s(data), "--out", s(run), "--resume"];
    args.extend_from_slice(extra);
    ok(bevgraph(&args))
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn trains_predicts_and_resumes() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    synth(&data);
    let run = tmp.path().join("run");
    // In two pieces: --stop-at 4 of the 6 steps, then --resume to the end.
    let out = ok(bevgraph(&[
        "train",
        "--config",
        TINY,
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--stop-at",
        "4",
    ]));
    let text = stdout(&out);
    assert!(text.contains("trained steps 0..4"), "{text}");
    assert!(text.contains("eval at step 3"), "{text}");
    assert!(
        text.contains("stopped at step 4 (--stop-at): continue with --resume"),
        "{text}"
    );
    let text = stdout(&resume(&data, &run, &[]));
    assert!(text.contains("resuming at step 4 of 6"), "{text}");
    assert!(text.contains("trained steps 4..6"), "{text}");
    assert!(!text.contains("stopped at"), "{text}");
    let log = std::fs::read_to_string(run.join("log.jsonl")).expect("log");
    let steps = log
        .lines()
        .filter(|l| l.contains("\"kind\":\"step\""))
        .count();
    assert_eq!(steps, 6, "{log}");
    for l in log.lines() {
        let v: serde_json::Value = serde_json::from_str(l).expect("json");
        if v["kind"] == "step" {
            assert!(
                v["loss"]["total"].as_f64().is_some_and(f64::is_finite),
                "{l}"
            );
        }
    }
    assert!(run.join("train.json").is_file());

    let pred = tmp.path().join("pred.jsonl");
    ok(bevgraph(&[
        "predict",
        "--checkpoint",
        s(&run.join("best")),
        "--dataset",
        s(&data),
        "--out",
        s(&pred),
    ]));
    assert_eq!(
        std::fs::read_to_string(&pred)
            .expect("pred")
            .lines()
            .count(),
        2
    );

    // Resume to 8 steps: starts at step 6.
    let text = stdout(&resume(&data, &run, &["--steps", "8"]));
    assert!(text.contains("resuming at step 6 of 8"), "{text}");
    assert!(text.contains("trained steps 6..8"), "{text}");

    // A fresh run into the same directory is refused.
    let out = bevgraph(&[
        "train",
        "--config",
        TINY,
        "--data",
        s(&data),
        "--out",
        s(&run),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--resume"), "{}", stderr(&out));
}

#[test]
fn bad_configs_name_the_problem() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    synth(&data);
    let tiny = std::fs::read_to_string(TINY).expect("preset");
    for (edit, expected) in [
        (
            tiny.replace("[optimizer]\n", "[optimizer]\nlearning_rate = 1.0\n"),
            "unknown field `learning_rate`",
        ),
        (
            tiny.replace("batch_size = 2", "batch_size = 0"),
            "batch_size: must be at least 1",
        ),
        (
            tiny.replace("pretrained = \"none\"", "pretrained = \"nowhere/w.pth\""),
            "scripts/fetch-weights.sh",
        ),
    ] {
        let cfg = tmp.path().join("bad.toml");
        std::fs::write(&cfg, edit).expect("write");
        let run = tmp.path().join("run-bad");
        let out = bevgraph(&[
            "train",
            "--config",
            s(&cfg),
            "--data",
            s(&data),
            "--out",
            s(&run),
        ]);
        assert_eq!(out.status.code(), Some(1), "{expected}");
        assert!(
            stderr(&out).contains(expected),
            "{expected}: {}",
            stderr(&out)
        );
        let _ = std::fs::remove_dir_all(&run);
    }
    let out = bevgraph(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&tmp.path().join("none")),
        "--resume",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("train.json"), "{}", stderr(&out));
}
