"""The bevgraph Python package against the bevgraph CLI (whose binary BEVGRAPH_BIN names;
crates/cli/tests/python_pkg.rs runs these tests with it): the reports are equal to the bit,
in-memory scenes score as files do, bad input raises with bevgraph's message, scenes and
datasets read back."""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest

import bevgraph

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "eval"
GT = EXAMPLES / "gt.jsonl"
PRED = EXAMPLES / "pred.jsonl"


def cli(*args):
    binary = os.environ.get("BEVGRAPH_BIN")
    if not binary:
        pytest.fail("BEVGRAPH_BIN is not set: it names the bevgraph binary these tests compare with")
    done = subprocess.run([binary, *map(str, args)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done


def cli_report(tmp_path, *args):
    out = tmp_path / "report.json"
    cli("eval", *args, "--json", out, "--quiet")
    return json.loads(out.read_text())


def test_the_report_is_the_clis_to_the_bit(tmp_path):
    want = cli_report(tmp_path, "--gt", GT, "--pred", PRED)
    got = bevgraph.eval_stsu(GT, PRED)
    assert got == want
    # Overrides, and the other protocol.
    want = cli_report(tmp_path, "--gt", GT, "--pred", PRED, "--match", "l1", "--empty-gt", "count")
    assert bevgraph.eval_stsu(str(GT), str(PRED), match="l1", empty_gt="count") == want
    want = cli_report(tmp_path, "--gt", GT, "--pred", PRED, "--protocol", "openlane-v2")
    assert bevgraph.eval_openlane(GT, PRED) == want


def test_scenes_in_memory_score_as_the_file_does():
    from_file = bevgraph.eval_stsu(GT, PRED)
    pred = bevgraph.read_scenes(PRED)
    assert isinstance(pred[0]["lanes"][0]["points"], np.ndarray)
    assert bevgraph.eval_stsu(GT, pred) == from_file
    # Plain lists do as well as arrays; the ground truth in memory has no visibility masks,
    # so it is compared with the file read the same way.
    gt = bevgraph.read_scenes(GT, kind="ground_truth")
    for s in gt:
        s.pop("visibility", None)
    plain = json.loads(json.dumps(pred, default=lambda a: a.tolist()))
    assert bevgraph.eval_stsu(gt, plain) == bevgraph.eval_stsu(gt, pred)


def test_bad_input_raises_with_the_message(tmp_path):
    bad = [{"token": "x", "lanes": [{"points": [[0.0, 1.0], [1.0]]}], "edges": [], "objects": []}]
    with pytest.raises(bevgraph.BevgraphError, match=r"<memory>:1:\d+: \[0\]\.lanes\[0\]\.points\[1\]: expected a point"):
        bevgraph.eval_stsu(GT, bad)
    broken = tmp_path / "pred.jsonl"
    broken.write_text(PRED.read_text().replace('"score"', '"scroe"', 1).replace("[", "{", 1))
    with pytest.raises(bevgraph.BevgraphError, match=r"pred\.jsonl:1:"):
        bevgraph.eval_stsu(GT, broken)
    with pytest.raises(bevgraph.BevgraphError, match="cannot read"):
        bevgraph.read_scenes(tmp_path / "missing.jsonl")
    with pytest.raises(ValueError, match="match"):
        bevgraph.eval_stsu(GT, PRED, match="nearest")
    with pytest.raises(TypeError, match="wrap it in a list"):
        bevgraph.eval_stsu(GT, bevgraph.read_scenes(PRED)[0])


def test_scenes_and_datasets_read_back(tmp_path):
    pred = bevgraph.read_scenes(PRED)
    out = tmp_path / "again.jsonl"
    bevgraph.write_scenes(out, pred)
    again = bevgraph.read_scenes(out)
    assert [s["token"] for s in again] == [s["token"] for s in pred]
    for a, b in zip(again, pred):
        for la, lb in zip(a["lanes"], b["lanes"]):
            assert np.array_equal(la["points"], lb["points"])
    data = tmp_path / "synth"
    cli("synth", "--out", data, "--samples", "4", "--seed", "3", "--size", "200x112", "--split", "val=0.5", "--threads", "1")
    ds = bevgraph.Dataset(data)
    assert len(ds) == 4 and ds.meta["counts"]["val"] == 2
    samples = list(ds)
    assert all(os.path.isfile(s.image) for s in samples)
    assert samples[0].global_pose is None
    assert [s.token for s in ds.split("val")] == [s.token for s in samples if s.split == "val"]
    # The dataset's ground truth handed back as predictions scores as bevgraph eval scores
    # the directory against that file.
    gt = [s.scene for s in ds.split("val")]
    for s in gt:
        s.pop("visibility")
    assert bevgraph.eval_stsu(data, gt) == cli_report(tmp_path, "--gt", data, "--split", "val", "--pred", _written(tmp_path, gt))


def _written(tmp_path, scenes):
    path = tmp_path / "as-pred.jsonl"
    bevgraph.write_scenes(path, scenes, kind="ground_truth")
    return path


def test_the_interpreter_lock_is_released_while_bevgraph_works(tmp_path):
    import threading
    import time

    # A file large enough for the call to take a while: the examples' scenes 1000 times over.
    gt, pred = bevgraph.read_scenes(GT, kind="ground_truth"), bevgraph.read_scenes(PRED)
    for s in gt:
        s.pop("visibility", None)
    copies = lambda scenes: [dict(s, token=f"{s['token']}-{k}") for k in range(1000) for s in scenes]
    big_gt, big_pred = tmp_path / "gt.jsonl", tmp_path / "pred.jsonl"
    bevgraph.write_scenes(big_gt, copies(gt), kind="ground_truth")
    bevgraph.write_scenes(big_pred, copies(pred))
    counts, done = [0], threading.Event()

    def count():
        while not done.is_set():
            counts[0] += 1

    counter = threading.Thread(target=count)
    counter.start()
    # How fast Python counts here when it may run (the main thread asleep) ...
    start, t = counts[0], time.perf_counter()
    time.sleep(0.2)
    free_rate = (counts[0] - start) / (time.perf_counter() - t)
    # ... and while bevgraph scores the files on one thread.
    start, t = counts[0], time.perf_counter()
    bevgraph.eval_stsu(big_gt, big_pred, threads=1)
    seconds = time.perf_counter() - t
    rate = (counts[0] - start) / seconds
    done.set()
    counter.join()
    print(f"counting at {rate:.0f}/s during the call ({seconds:.3f} s), {free_rate:.0f}/s free")
    assert seconds > 0.1, f"the call took {seconds} s: too short to tell"
    # With the lock held, Python could count only in the call's Python parts (about a tenth
    # of the free rate when measured so).
    assert rate > 0.3 * free_rate, f"{rate:.0f} counts/s during the call, {free_rate:.0f}/s free"


def test_scenes_in_memory_are_checked_as_files_are():
    # Scenes in memory are read directly when they are plain (numpy arrays, lists,
    # floats), by the text reader otherwise; both score alike and refuse alike.
    from_file = bevgraph.eval_stsu(GT, PRED)
    pred = bevgraph.read_scenes(PRED)
    as32 = [dict(s, lanes=[dict(l, points=l["points"].astype(np.float32).astype(np.float64)) for l in s["lanes"]]) for s in pred]
    assert bevgraph.eval_stsu(GT, as32) == bevgraph.eval_stsu(GT, json.loads(json.dumps(as32, default=lambda a: a.tolist())))
    # An integer score and a tuple of scenes take the text reader's way, to the same result.
    ints = [dict(s, lanes=[dict(l, score=1) for l in s["lanes"]]) for s in pred]
    assert bevgraph.eval_stsu(GT, tuple(ints)) == bevgraph.eval_stsu(GT, json.loads(json.dumps(ints, default=lambda a: a.tolist())))
    assert bevgraph.eval_stsu(GT, tuple(pred)) == from_file
    token = bevgraph.read_scenes(GT, kind="ground_truth")[0]["token"]
    scene = {"token": token, "lanes": [{"points": [[0.0, 2.0], [0.0, 11.0], [0.0, 20.0]], "score": 0.9}], "edges": [], "objects": []}
    bevgraph.eval_stsu(GT, [scene], allow_missing=True)
    for bad, message in [
        ([dict(scene, lanes=[{"points": [["0", "2"], ["0", "11"], ["0", "20"]], "score": 0.9}])], "points"),
        ([dict(scene, lanes=[{"points": [[True, False], [0.0, 11.0], [0.0, 20.0]], "score": 0.9}])], "points"),
        ([scene, scene], "token"),
        ([dict(scene, edges=[[0, 3]])], "edges"),
        ([dict(scene, colour="red")], None),
    ]:
        if message is None:
            # An unknown field is a warning in predictions, as in files.
            bevgraph.eval_stsu(GT, bad, allow_missing=True)
            continue
        with pytest.raises(bevgraph.BevgraphError, match=message):
            bevgraph.eval_stsu(GT, bad, allow_missing=True)
