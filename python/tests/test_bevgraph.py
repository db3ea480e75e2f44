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


def _same_scenes(a, b):
    assert [s["token"] for s in a] == [s["token"] for s in b]
    for x, y in zip(a, b):
        assert len(x["lanes"]) == len(y["lanes"])
        for lx, ly in zip(x["lanes"], y["lanes"]):
            assert np.array_equal(lx["points"], ly["points"]) and lx.get("score") == ly.get("score")
        assert x["edges"] == y["edges"]
        assert np.array_equal(x.get("association"), y.get("association"))
        assert len(x["objects"]) == len(y["objects"])
        for ox, oy in zip(x["objects"], y["objects"]):
            assert {k: v for k, v in ox.items() if k != "center"} == {k: v for k, v in oy.items() if k != "center"}
            assert np.array_equal(ox["center"], oy["center"])


def test_the_model_predicts_as_the_cli_does(tmp_path):
    demo = ROOT / "models" / "demo"
    images = tmp_path / "images"
    images.mkdir()
    frame = ROOT / "testdata" / "nuscenes-frame" / "CAM_FRONT.jpg"
    (images / "frame.jpg").write_bytes(frame.read_bytes())
    cli("predict", "--checkpoint", demo, "--images", images, "--out", tmp_path / "pred.jsonl")
    want = bevgraph.read_scenes(tmp_path / "pred.jsonl")
    model = bevgraph.Model(demo)
    assert model.config["input_size"]
    got = model.predict([images / "frame.jpg"])
    _same_scenes(got, want)
    # The same pixels as an array, and an explicit camera equal to the default.
    pixels = bevgraph.read_image(images / "frame.jpg")
    assert pixels.shape == (900, 1600, 3) and pixels.dtype == np.uint8
    nusc = {"fx": 1266.417, "fy": 1266.417, "cx": 816.267, "cy": 491.507, "width": 1600, "height": 900}
    _same_scenes(model.predict([pixels], camera=nusc, tokens=["frame"]), want)
    # Another camera height changes the scene (the flat world's scale).
    other = model.predict([pixels], camera_height=2.5, tokens=["frame"])
    assert not all(np.array_equal(a["points"], b["points"]) for a, b in zip(other[0]["lanes"], want[0]["lanes"])) or len(other[0]["lanes"]) != len(want[0]["lanes"])
    with pytest.raises(bevgraph.BevgraphError, match="uint8"):
        model.predict([pixels.astype(np.float32)])
    with pytest.raises(bevgraph.BevgraphError, match="camera_height"):
        model.predict([pixels], camera_height=-1.0)
    with pytest.raises(bevgraph.BevgraphError, match="unknown fields"):
        model.predict([pixels], camera={"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0, "skew": 0.0})
    with pytest.raises(bevgraph.BevgraphError, match="config.json"):
        bevgraph.Model(tmp_path)
    with pytest.raises(bevgraph.BevgraphError, match="engine"):
        bevgraph.Model(demo, engine="tensorrt")
    with pytest.raises(bevgraph.BevgraphError, match="need engine"):
        bevgraph.Model(demo, onnx=tmp_path / "x.onnx")


def test_the_model_on_onnx_runtime_predicts_as_the_cli_does(tmp_path, monkeypatch):
    library = os.environ.get("BEVGRAPH_ORT_LIBRARY")
    if not library:
        pytest.skip("BEVGRAPH_ORT_LIBRARY is not set (the harness sets it when libonnxruntime is found)")
    demo = ROOT / "models" / "demo"
    images = tmp_path / "images"
    images.mkdir()
    (images / "frame.jpg").write_bytes((ROOT / "testdata" / "nuscenes-frame" / "CAM_FRONT.jpg").read_bytes())
    cli("predict", "--checkpoint", demo, "--images", images, "--out", tmp_path / "pred.jsonl",
        "--engine", "ort", "--ort-library", library)
    want = bevgraph.read_scenes(tmp_path / "pred.jsonl")
    model = bevgraph.Model(demo, engine="ort", ort_library=library)
    assert model.engine == "ort"
    _same_scenes(model.predict([images / "frame.jpg"]), want)
    # The model file `bevgraph export` writes for it, with the same graph, gives the same;
    # one exported at another input size is refused, naming the file.
    cli("export", "--checkpoint", demo, "--out", tmp_path / "demo.onnx", "--attention", "ort-fused")
    from_file = bevgraph.Model(demo, engine="ort", ort_library=library, onnx=tmp_path / "demo.onnx", threads=2)
    _same_scenes(from_file.predict([images / "frame.jpg"]), want)
    cli("export", "--checkpoint", demo, "--out", tmp_path / "big.onnx", "--input-size", "224x400")
    with pytest.raises(bevgraph.BevgraphError, match="big.onnx: exported for"):
        bevgraph.Model(demo, engine="ort", ort_library=library, onnx=tmp_path / "big.onnx")
    # Without a library named, the one of an installed `onnxruntime` package (here a stand-in
    # whose library is a link to the same file).
    capi = tmp_path / "site" / "onnxruntime" / "capi"
    capi.mkdir(parents=True)
    (capi.parent / "__init__.py").write_text("")
    (capi / "libonnxruntime.so.1.32.0").symlink_to(os.path.realpath(library))
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.delenv("ORT_DYLIB_PATH", raising=False)
    assert bevgraph._onnxruntime_library() == str(capi / "libonnxruntime.so.1.32.0")
    _same_scenes(bevgraph.Model(demo, engine="ort").predict([images / "frame.jpg"]), want)
