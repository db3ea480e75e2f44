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
        (
            tiny.replace("batch_size = 2", "batch_size = 2\ndevice = \"gpu\""),
            "unknown device \"gpu\": expected auto, cpu, wgpu, cuda or cuda:N",
        ),
        (
            tiny.replace("batch_size = 2", "batch_size = 2\nval_split = \"train\""),
            "val_split: is the train split (train)",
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

/// `--device` and the splits from the command line: a backend this build lacks names its
/// feature, an empty train split lists the dataset's splits, and a run trained on the val
/// split (validated on the train split) logs the device it trained on.
#[test]
fn devices_and_splits_from_the_command_line() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    synth(&data);
    let train = |run: &str, extra: &[&str]| {
        let run = tmp.path().join(run);
        let mut args = vec!["train", "--config", TINY, "--data", s(&data), "--out"];
        args.push(s(&run));
        args.extend_from_slice(extra);
        (bevgraph(&args), run)
    };
    let (out, _) = train("bad-device", &["--device", "gpu"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("unknown device \"gpu\""),
        "{}",
        stderr(&out)
    );
    #[cfg(not(feature = "cuda"))]
    {
        let (out, _) = train("no-cuda", &["--device", "cuda:1"]);
        assert_eq!(out.status.code(), Some(1));
        assert!(
            stderr(&out).contains("device cuda:1 needs bevgraph built with `--features cuda`"),
            "{}",
            stderr(&out)
        );
    }
    let (out, _) = train("unassigned", &["--train-split", "unassigned"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out)
            .contains("no samples in the unassigned split (the dataset's splits: train 6, val 2)"),
        "{}",
        stderr(&out)
    );
    let (out, _) = train("same", &["--val-split", "train"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("is the train split"),
        "{}",
        stderr(&out)
    );

    let (out, run) = train(
        "on-val",
        &[
            "--device",
            "cpu",
            "--train-split",
            "val",
            "--val-split",
            "train",
            "--steps",
            "2",
        ],
    );
    ok(out);
    let resolved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("train.json")).expect("train.json"))
            .expect("json");
    assert_eq!(
        (
            &resolved["device"],
            &resolved["train_split"],
            &resolved["val_split"]
        ),
        (&"cpu".into(), &"val".into(), &"train".into())
    );
    let log = std::fs::read_to_string(run.join("log.jsonl")).expect("log");
    let start: serde_json::Value =
        serde_json::from_str(log.lines().next().expect("a line")).expect("json");
    assert_eq!(start["kind"], "start");
    assert!(
        start["backend"]
            .as_str()
            .is_some_and(|b| b.contains("Flex")),
        "{start}"
    );
    let eval = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("json"))
        .find(|l| l["kind"] == "eval")
        .expect("a validation");
    assert_eq!(eval["samples"], 6, "validated on the 6 train samples");
}
