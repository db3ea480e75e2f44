//! `bevgraph predict --device wgpu` then `bevgraph eval` (built with `--features wgpu`,
//! scripts/cubecl-tests.sh): the same scenes as on the CPU, scored. Without a wgpu adapter
//! the test says SKIPPED (BEVGRAPH_REQUIRE_WGPU=1 or BEVGRAPH_REQUIRE_ALL=1: a failure).

use crate::common::{bevgraph, eval_all, ok, predict_all_args, s, tiny_checkpoint};
use scene::ReadOptions;

#[test]
fn predict_on_wgpu_then_eval() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds) = (tmp.path().join("ck"), tmp.path().join("ds"));
    tiny_checkpoint(&ck);
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&ds),
        "--samples",
        "3",
        "--size",
        "160x90",
        "--threads",
        "1",
    ]));
    let (on_cpu, on_gpu) = (tmp.path().join("cpu.jsonl"), tmp.path().join("gpu.jsonl"));
    ok(bevgraph(&predict_all_args(
        &ck,
        &ds,
        &on_cpu,
        &["--device", "cpu"],
    )));
    let run = bevgraph(&predict_all_args(&ck, &ds, &on_gpu, &["--device", "wgpu"]));
    let stderr = String::from_utf8_lossy(&run.stderr);
    if !run.status.success() && stderr.contains("cannot be opened") {
        testkit::skip(
            "predict_on_wgpu_then_eval",
            testkit::Tool::Wgpu,
            &format!(
                "{} (Mesa's software Vulkan: apt-get install mesa-vulkan-drivers libvulkan1)",
                stderr.trim()
            ),
        );
        return;
    }
    let run = ok(run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("predicted 3 scenes") && !stdout.contains("Flex"),
        "{stdout}"
    );

    let dataset = dataset::Dataset::open(&ds).expect("open the dataset");
    let read = |p: &std::path::Path| {
        scene::read_scenes(p, &ReadOptions::prediction(&dataset.classes))
            .expect("valid prediction scenes")
            .scenes
    };
    let (cpu, gpu) = (read(&on_cpu), read(&on_gpu));
    assert_eq!(cpu.len(), 3);
    for (a, b) in cpu.iter().zip(&gpu) {
        assert_eq!(a.token, b.token);
        assert_eq!(a.lanes.len(), b.lanes.len(), "{}: lanes", a.token);
        assert_eq!(a.objects.len(), b.objects.len(), "{}: objects", a.token);
        for (x, y) in a.lanes.lanes.iter().zip(&b.lanes.lanes) {
            for (p, q) in x.points.iter().zip(&y.points) {
                let off = (p[0] - q[0]).abs().max((p[1] - q[1]).abs());
                assert!(off < 5e-2, "{}: {p:?} vs {q:?}", a.token);
            }
        }
    }
    let eval = ok(eval_all(&ds, &on_gpu, &[]));
    assert!(
        String::from_utf8_lossy(&eval.stdout).contains("M-F"),
        "{}",
        String::from_utf8_lossy(&eval.stdout)
    );
}
