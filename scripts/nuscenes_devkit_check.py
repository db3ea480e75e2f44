#!/usr/bin/env python3
"""Loads a nuScenes export of bevgraph's synthetic world in the official nuscenes-devkit
and checks it against the export's own summary.

    python scripts/nuscenes_devkit_check.py --dataroot DIR --version v1.0-synth \
        --expect DIR/export-summary.json

`--expect` is the JSON that `bevgraph export-nuscenes` writes (ExportSummary: samples,
annotations, and per location the lanes, lane connectors and arcline paths). Checked:

- `NuScenes(version, dataroot)` loads every table; the counts of scenes, samples,
  CAM_FRONT key frames and annotations are the summary's; every sample's CAM_FRONT image
  exists with the size its sample_data says; every annotation's category resolves.
- `NuScenesMap(dataroot, location)` loads each map (version >= 1.3); its lane and lane
  connector counts are the summary's; `discretize_lanes` at 0.25 m gives at least two poses
  for every lane and connector, consecutive poses at most 0.25 m apart (plus float slack);
  every lane's first pose is its first arcline path's start pose; every outgoing
  connectivity token is a lane or connector of the map, and each successor starts within
  0.1 m of where its predecessor ends.
- `get_closest_lane` at the ego position of each sample finds a lane within 5 m.

Prints one line per check and exits 1 on the first failure (0 when all pass).
"""

import argparse
import json
import math
import os
import sys


def fail(msg):
    print(f"FAIL: {msg}")
    sys.exit(1)


def ok(msg):
    print(f"ok: {msg}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataroot", required=True)
    ap.add_argument("--version", required=True)
    ap.add_argument("--expect", required=True, help="export-summary.json of the export")
    a = ap.parse_args()

    from nuscenes.nuscenes import NuScenes
    from nuscenes.map_expansion.map_api import NuScenesMap
    from PIL import Image

    with open(a.expect) as f:
        expect = json.load(f)

    nusc = NuScenes(version=a.version, dataroot=a.dataroot, verbose=False)
    n = expect["samples"]
    if len(nusc.scene) != n or len(nusc.sample) != n:
        fail(f"{len(nusc.scene)} scenes / {len(nusc.sample)} samples, expected {n}")
    ok(f"NuScenes loads {a.version}: {n} scenes, {n} samples")
    if len(nusc.sample_annotation) != expect["annotations"]:
        fail(f"{len(nusc.sample_annotation)} annotations, expected {expect['annotations']}")
    ok(f"{len(nusc.sample_annotation)} annotations")

    for sample in nusc.sample:
        if "CAM_FRONT" not in sample["data"]:
            fail(f"sample {sample['token']} has no CAM_FRONT key frame")
        sd = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
        path = os.path.join(a.dataroot, sd["filename"])
        if not os.path.isfile(path):
            fail(f"{path} is missing")
        with Image.open(path) as img:
            if img.size != (sd["width"], sd["height"]):
                fail(f"{path} is {img.size}, sample_data says {(sd['width'], sd['height'])}")
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        if len(cs["camera_intrinsic"]) != 3:
            fail(f"calibrated_sensor {cs['token']}: camera_intrinsic is not 3 x 3")
        for ann_token in sample["anns"]:
            nusc.get("sample_annotation", ann_token)["category_name"]
    ok("every sample has its CAM_FRONT image at the size its sample_data says")

    by_location = {}
    for sample in nusc.sample:
        scene = nusc.get("scene", sample["scene_token"])
        loc = nusc.get("log", scene["log_token"])["location"]
        by_location.setdefault(loc, []).append(sample)

    res = 0.25
    for loc_summary in expect["locations"]:
        loc = loc_summary["location"]
        nmap = NuScenesMap(dataroot=a.dataroot, map_name=loc)
        if len(nmap.lane) != loc_summary["lanes"]:
            fail(f"{loc}: {len(nmap.lane)} lanes, expected {loc_summary['lanes']}")
        if len(nmap.lane_connector) != loc_summary["lane_connectors"]:
            fail(f"{loc}: {len(nmap.lane_connector)} lane connectors, "
                 f"expected {loc_summary['lane_connectors']}")
        paths = sum(len(nmap.arcline_path_3[r["token"]]) for r in nmap.lane + nmap.lane_connector)
        if paths != loc_summary["arcline_paths"]:
            fail(f"{loc}: {paths} arcline paths, expected {loc_summary['arcline_paths']}")
        ok(f"NuScenesMap loads {loc} (version {nmap.version}): {len(nmap.lane)} lanes, "
           f"{len(nmap.lane_connector)} connectors, {paths} arcline paths")

        tokens = [r["token"] for r in nmap.lane + nmap.lane_connector]
        poses = nmap.discretize_lanes(tokens, res)
        worst_step = 0.0
        for t in tokens:
            p = poses[t]
            if len(p) < 2:
                fail(f"{loc}: lane {t} discretises to {len(p)} poses")
            start = nmap.arcline_path_3[t][0]["start_pose"]
            if math.hypot(p[0][0] - start[0], p[0][1] - start[1]) > 1e-6:
                fail(f"{loc}: lane {t} starts at {p[0][:2]}, its first path at {start[:2]}")
            for q0, q1 in zip(p, p[1:]):
                worst_step = max(worst_step, math.hypot(q1[0] - q0[0], q1[1] - q0[1]))
        if worst_step > res + 1e-6:
            fail(f"{loc}: consecutive poses {worst_step:.4f} m apart (resolution {res})")
        ok(f"{loc}: every lane discretises at {res} m (largest step {worst_step:.4f} m)")

        worst_gap = 0.0
        edges = 0
        for t in tokens:
            for s in nmap.get_outgoing_lane_ids(t):
                if s not in poses:
                    fail(f"{loc}: lane {t} leads into {s}, which is not a lane of the map")
                end, first = poses[t][-1], poses[s][0]
                worst_gap = max(worst_gap, math.hypot(first[0] - end[0], first[1] - end[1]))
                if t not in nmap.get_incoming_lane_ids(s):
                    fail(f"{loc}: {s} does not list {t} as incoming")
                edges += 1
        if worst_gap > 0.1:
            fail(f"{loc}: a successor starts {worst_gap:.3f} m from its predecessor's end")
        ok(f"{loc}: {edges} connectivity edges, successors start within {worst_gap:.4f} m")

        for sample in by_location.get(loc, []):
            sd = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
            pose = nusc.get("ego_pose", sd["ego_pose_token"])
            x, y = pose["translation"][:2]
            lane = nmap.get_closest_lane(x, y, radius=5)
            if not lane:
                fail(f"{loc}: no lane within 5 m of the ego of sample {sample['token']}")
        ok(f"{loc}: a lane within 5 m of every ego position ({len(by_location.get(loc, []))} samples)")

    print("all checks passed")


if __name__ == "__main__":
    main()
