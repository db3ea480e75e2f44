#!/usr/bin/env python3
"""Writes the committed seed inputs of the fuzz targets into fuzz/seeds/<target>/, all made by
bevgraph itself (no third-party data):

    python3 fuzz/make_seeds.py [BEVGRAPH]      # BEVGRAPH: default target/debug/bevgraph

- nuscenes_tables, nuscenes_map: `bevgraph export-nuscenes` of one synthetic world: its ten
  tables joined with NUL bytes (the order of fuzz_targets/nuscenes_tables.rs), and its map
  expansion reduced to 4 lanes and 2 connectors (the whole map of one world is half a megabyte:
  a seed that big slows every execution).
- dataset: that export after `bevgraph prepare nuscenes`: dataset.json and samples.jsonl joined
  with a NUL byte (the target creates the images its samples name).
- scene_json: the small ground truth and predictions of tests/malformed/eval/.
- av2_map: a two-lane map archive. (av2_feather has no committed seed: scripts/fuzz.sh reads
  the real calibration files of testdata/av2-log in place.)
- image: a PNG (tests/malformed/image/ok.png), a synthetic camera JPEG and a visibility mask
  from `bevgraph synth`.
- checkpoint: `bevgraph train --steps 1` of a very small network (ResNet width 2, d_model 8):
  config.json and model.bpk joined with a NUL byte.
- stsu_checkpoint: small checkpoints in the STSU reference code's layout (`torch.save` of a
  dict with `model`, `optimizer`, `epoch`; keys of its backbone twice, a packed attention
  projection, a batch counter), in PyTorch's zip and legacy formats. Written only when
  BEVGRAPH_TORCH_PYTHON names a Python with torch (bench/setup.sh makes one).
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SEEDS = os.path.join(HERE, "seeds")
TABLES = ["log", "scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose",
          "sample_annotation", "instance", "category"]


def put(target, name, data):
    d = os.path.join(SEEDS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)
    print(f"seeds/{target}/{name}: {len(data)} bytes")


def read(path):
    with open(path, "rb") as f:
        return f.read()


def run(bevgraph, *args):
    subprocess.run([bevgraph, *args], check=True, stdout=subprocess.DEVNULL)


def small_map(m):
    lanes, connectors = m["lane"][:4], m["lane_connector"][:2]
    tokens = [r["token"] for r in lanes + connectors]
    return {"version": m["version"], "lane": lanes, "lane_connector": connectors,
            "arcline_path_3": {t: m["arcline_path_3"][t] for t in tokens},
            "connectivity": {t: m["connectivity"][t] for t in tokens}}


def av2_lane(lane_id, x, successors):
    return {"id": lane_id, "is_intersection": False, "lane_type": "VEHICLE",
            "left_lane_boundary": [{"x": x - 1.8, "y": 0.0, "z": 0.0},
                                   {"x": x - 1.8, "y": 30.0, "z": 0.1}],
            "right_lane_boundary": [{"x": x + 1.8, "y": 0.0, "z": 0.0},
                                    {"x": x + 1.9, "y": 15.0, "z": 0.0},
                                    {"x": x + 1.8, "y": 30.0, "z": 0.1}],
            "successors": successors, "predecessors": [], "left_neighbor_id": None,
            "right_neighbor_id": None}


def tiny_network(config):
    """A resolved model config shrunk to a few thousand weights."""
    c = json.loads(json.dumps(config))
    c["backbone"]["ResNet"]["width"] = 2
    c["head"]["aspp"]["channels"] = 8
    c["transformer"].update({"d_model": 8, "n_heads": 2, "d_ff": 8})
    c["num_lane_queries"] = 2
    c["num_object_queries"] = 2
    c["lane_head"].update({"hidden": 8, "assoc_dim": 4, "assoc_hidden": 8, "classifier_hidden": 4})
    c["object_head"]["hidden"] = 8
    return c


def main():
    bevgraph = os.path.abspath(sys.argv[1] if len(sys.argv) > 1
                               else os.path.join(ROOT, "target", "debug", "bevgraph"))
    tmp = tempfile.mkdtemp(prefix="bevgraph-seeds-")
    try:
        nusc, ds = os.path.join(tmp, "nusc"), os.path.join(tmp, "ds")
        run(bevgraph, "export-nuscenes", "--out", nusc, "--samples", "1", "--seed", "1",
            "--threads", "1")
        tables = [read(os.path.join(nusc, "v1.0-synth", t + ".json")) for t in TABLES]
        put("nuscenes_tables", "export-1.bin", b"\0".join(tables))
        expansion = os.path.join(nusc, "maps", "expansion")
        for name in sorted(os.listdir(expansion)):
            with open(os.path.join(expansion, name)) as f:
                m = json.load(f)
            put("nuscenes_map", name, json.dumps(small_map(m), separators=(",", ":")).encode())
        run(bevgraph, "prepare", "nuscenes", "--dataroot", nusc, "--out", ds, "--threads", "1")
        put("dataset", "prepared-1.bin",
            read(os.path.join(ds, "dataset.json")) + b"\0" + read(os.path.join(ds, "samples.jsonl")))

        for name in ["gt.jsonl", "pred.jsonl"]:
            put("scene_json", name, read(os.path.join(ROOT, "tests", "malformed", "eval", name)))
        archive = {"lane_segments": {"11": av2_lane(11, 0.0, [12]), "12": av2_lane(12, 0.5, [])},
                   "drivable_areas": {}, "pedestrian_crossings": {}}
        put("av2_map", "two-lanes.json", json.dumps(archive).encode())

        synth = os.path.join(tmp, "synth")
        run(bevgraph, "synth", "--out", synth, "--samples", "1", "--seed", "1", "--size", "64x36",
            "--threads", "1")
        token = "synth-00000001-000000"
        put("image", "camera.png", read(os.path.join(ROOT, "tests", "malformed", "image", "ok.png")))
        put("image", "camera.jpg", read(os.path.join(synth, "images", token + ".jpg")))
        put("image", "mask.png", read(os.path.join(synth, "masks", token + ".png")))

        first = os.path.join(tmp, "first")
        run(bevgraph, "train", "--config", os.path.join(ROOT, "configs", "train", "synth-tiny.toml"),
            "--data", synth, "--out", first, "--steps", "1", "--threads", "1")
        with open(os.path.join(first, "train.json")) as f:
            train = json.load(f)
        with open(os.path.join(first, "last", "config.json")) as f:
            train["model"] = {"full": tiny_network(json.load(f))}
        small_cfg = os.path.join(tmp, "small-train.json")
        with open(small_cfg, "w") as f:
            json.dump(train, f)
        second = os.path.join(tmp, "second")
        run(bevgraph, "train", "--config", small_cfg, "--data", synth, "--out", second,
            "--steps", "1", "--threads", "1")
        last = os.path.join(second, "last")
        put("checkpoint", "small-network.bin",
            read(os.path.join(last, "config.json")) + b"\0" + read(os.path.join(last, "model.bpk")))
    finally:
        shutil.rmtree(tmp)
    torch_seeds()


STSU_SEED = """
import sys, torch
from collections import OrderedDict
sd = OrderedDict()
for prefix in ("backbone.0.", "backbone.backbone_net."):
    sd[prefix + "encoder.conv1.weight"] = torch.arange(32 * 3 * 9, dtype=torch.float32).reshape(32, 3, 3, 3) / 100
    sd[prefix + "encoder.bn1.weight"] = torch.ones(32)
    sd[prefix + "encoder.bn1.num_batches_tracked"] = torch.tensor(3)
sd["transformer.encoder.layers.0.self_attn.in_proj_weight"] = torch.ones(12, 4)
sd["transformer.encoder.layers.0.self_attn.in_proj_bias"] = torch.zeros(12)
sd["class_embed.layers.2.weight"] = torch.ones(3, 8)
sd["coord_refiner.pred2.bias"] = torch.zeros(9)
ckpt = {"model": sd, "optimizer": {"state": {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(3)}},
        "param_groups": [{"lr": 1e-5, "params": [0]}]}, "epoch": 1, "best_iou": 0.0}
torch.save(ckpt, sys.argv[1])
torch.save(ckpt, sys.argv[2], _use_new_zipfile_serialization=False)
"""


def torch_seeds():
    python = os.environ.get("BEVGRAPH_TORCH_PYTHON")
    if not python:
        print("stsu_checkpoint seeds skipped: BEVGRAPH_TORCH_PYTHON is not set", file=sys.stderr)
        return
    tmp = tempfile.mkdtemp()
    try:
        zip_path, legacy_path = os.path.join(tmp, "zip.pth"), os.path.join(tmp, "legacy.pth")
        subprocess.run([python, "-c", STSU_SEED, zip_path, legacy_path], check=True)
        put("stsu_checkpoint", "reference-layout-zip.pth", read(zip_path))
        put("stsu_checkpoint", "reference-layout-legacy.pth", read(legacy_path))
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
