//! Measures how fast scene files parse: writes a synthetic prediction file (default
//! 10,000 scenes × 40 lanes, 40 × 40 association, 20 objects) and reads it back, beside
//! serde_json alone and beside the reader serde's derive would give (`Derived`: the same
//! fields, unknown keys collected by `serde_ignored`, no validation): the yardstick for
//! keeping `scene::de`'s hand-written visitors.
//!
//! With `cap LANES scene|derived`, it writes one scene of LANES lanes (a hostile file:
//! `scene::MAX_LANES` is 1000) and reads it with one reader, printing the time and the
//! process's peak resident memory: run once per reader, each in its own process.
//!
//! ```text
//! cargo run --release -p scene --example parse_speed -- [SCENES] [LANES] [OBJECTS]
//! cargo run --release -p scene --example parse_speed -- cap 3000000 scene
//! cargo run --release -p scene --example parse_speed -- cap 3000000 derived
//! ```

use std::time::Instant;

use scene::{
    Centerline, ClassList, LaneGraph, Object, ReadOptions, Scene, read_scenes, write_scenes,
};

/// A small deterministic generator (no dependency): xorshift64*.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn synth(n_scenes: usize, n_lanes: usize, n_objects: usize, with_association: bool) -> Vec<Scene> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let classes = ClassList::paper();
    (0..n_scenes)
        .map(|s| Scene {
            token: format!("scene-{s:06}"),
            lanes: LaneGraph {
                lanes: (0..n_lanes)
                    .map(|_| Centerline {
                        points: (0..3)
                            .map(|_| [rng.next() * 50.0 - 25.0, rng.next() * 49.0 + 1.0])
                            .collect(),
                        score: Some(rng.next()),
                    })
                    .collect(),
                edges: (1..n_lanes).map(|i| [i - 1, i]).collect(),
                association: with_association
                    .then(|| (0..n_lanes * n_lanes).map(|_| rng.next()).collect()),
            },
            objects: (0..n_objects)
                .map(|k| Object {
                    class: classes.names()[k % classes.len()].clone(),
                    center: [rng.next() * 50.0 - 25.0, rng.next() * 49.0 + 1.0],
                    length: 1.0 + rng.next() * 10.0,
                    width: 0.5 + rng.next() * 2.0,
                    yaw: rng.next() * std::f64::consts::PI,
                    score: Some(rng.next()),
                })
                .collect(),
            visibility: None,
            semantic: None,
        })
        .collect()
}

/// A scene as serde's derive reads it (the replacement `scene::de` is measured against).
#[derive(serde::Deserialize)]
#[allow(dead_code)]
struct Derived {
    token: String,
    lanes: Vec<DerivedLane>,
    #[serde(default)]
    edges: Vec<[usize; 2]>,
    #[serde(default)]
    association: Option<Vec<Vec<f64>>>,
    #[serde(default)]
    objects: Vec<DerivedObject>,
}

#[derive(serde::Deserialize)]
#[allow(dead_code)]
struct DerivedLane {
    points: Vec<[f64; 2]>,
    #[serde(default)]
    score: Option<f64>,
}

#[derive(serde::Deserialize)]
#[allow(dead_code)]
struct DerivedObject {
    class: String,
    center: [f64; 2],
    length: f64,
    width: f64,
    yaw: f64,
    #[serde(default)]
    score: Option<f64>,
}

/// One line through `Derived`, its unknown keys collected.
fn derived(line: &str) -> Result<(Derived, Vec<String>), serde_json::Error> {
    let mut unknown = Vec::new();
    let mut de = serde_json::Deserializer::from_str(line);
    let v = serde_ignored::deserialize(&mut de, |p| unknown.push(p.to_string()))?;
    de.end()?;
    Ok((v, unknown))
}

/// The process's peak resident memory (`VmHWM`, kB), where /proc has it.
fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// `cap LANES READER`: one scene of `lanes` lanes read by `reader`.
fn cap(lanes: usize, reader: &str) -> Result<(), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("hostile.jsonl");
    let mut text = String::with_capacity(lanes * 40 + 64);
    text.push_str("{\"token\":\"h\",\"lanes\":[");
    for i in 0..lanes {
        if i > 0 {
            text.push(',');
        }
        text.push_str("{\"points\":[[0.5,1.5],[1.5,20.5],[2.5,40.5]]}");
    }
    text.push_str("],\"edges\":[],\"objects\":[]}\n");
    std::fs::write(&path, &text)?;
    let bytes = text.len();
    drop(text);
    let before = peak_rss_kb().unwrap_or(0);
    let t = Instant::now();
    let outcome = match reader {
        "scene" => match read_scenes(&path, &ReadOptions::prediction(&ClassList::paper())) {
            Ok(r) => format!("read {} lanes", r.scenes[0].lanes.len()),
            Err(e) => format!("refused: {e}"),
        },
        "derived" => {
            let text = std::fs::read_to_string(&path)?;
            let (scene, _) = derived(text.trim_end())?;
            let n = scene.lanes.len();
            if n > scene::MAX_LANES {
                format!(
                    "read {n} lanes, then refused (more than {})",
                    scene::MAX_LANES
                )
            } else {
                format!("read {n} lanes")
            }
        }
        other => return Err(format!("reader {other:?}: expected scene or derived").into()),
    };
    let s = t.elapsed().as_secs_f64();
    let peak = peak_rss_kb().unwrap_or(0);
    println!(
        "cap: {reader}, one scene of {lanes} lanes ({:.1} MB): {s:.3} s, peak RSS {:.1} MB (before reading {:.1} MB): {}",
        bytes as f64 / 1e6,
        peak as f64 / 1e3,
        before as f64 / 1e3,
        outcome.chars().take(120).collect::<String>()
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    if raw.first().map(String::as_str) == Some("cap") {
        let lanes = raw.get(1).ok_or("cap LANES READER")?.parse()?;
        return cap(lanes, raw.get(2).map_or("scene", String::as_str));
    }
    let args: Vec<usize> = raw.iter().map(|a| a.parse()).collect::<Result<_, _>>()?;
    let n_scenes = args.first().copied().unwrap_or(10_000);
    let n_lanes = args.get(1).copied().unwrap_or(40);
    let n_objects = args.get(2).copied().unwrap_or(20);
    let dir = tempfile::tempdir()?;
    let classes = ClassList::paper();
    for with_association in [false, true] {
        let scenes = synth(n_scenes, n_lanes, n_objects, with_association);
        let path = dir.path().join("pred.jsonl");
        let t = Instant::now();
        write_scenes(&path, &scenes)?;
        let write_s = t.elapsed().as_secs_f64();
        let bytes = std::fs::metadata(&path)?.len();
        let mut best = f64::INFINITY;
        let mut read = None;
        for _ in 0..3 {
            let t = Instant::now();
            read = Some(read_scenes(&path, &ReadOptions::prediction(&classes))?);
            best = best.min(t.elapsed().as_secs_f64());
        }
        if read.map(|r| r.scenes) != Some(scenes) {
            return Err("the scenes read back differ from those written".into());
        }
        println!(
            "{n_scenes} scenes x {n_lanes} lanes, {n_objects} objects, association {}: {:.1} MB, write {:.3} s, read {:.3} s ({:.0} MB/s)",
            if with_association { "yes" } else { "no " },
            bytes as f64 / 1e6,
            write_s,
            best,
            bytes as f64 / 1e6 / best
        );
        baseline(&path);
    }
    Ok(())
}

/// For comparison: serde_json alone, skipping every value, and building a `Value` tree,
/// one line at a time on one thread.
fn baseline(path: &std::path::Path) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let t = Instant::now();
    let mut n = 0;
    for line in text.lines() {
        if serde_json::from_str::<serde::de::IgnoredAny>(line).is_ok() {
            n += 1;
        }
    }
    println!(
        "  serde_json skipping values (IgnoredAny), {n} lines: {:.3} s",
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let mut n = 0;
    for line in text.lines() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
            n += v.as_object().map_or(0, |o| o.len());
        }
    }
    println!(
        "  serde_json building a Value tree ({n} fields): {:.3} s",
        t.elapsed().as_secs_f64()
    );
    let mut best = f64::INFINITY;
    let mut n = 0;
    for _ in 0..3 {
        let t = Instant::now();
        n = 0;
        for line in text.lines() {
            if let Ok((d, _)) = derived(line) {
                n += d.lanes.len();
            }
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("  serde derive (Derived, serde_ignored, no validation; {n} lanes): {best:.3} s");
}
