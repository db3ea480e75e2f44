#!/usr/bin/env python3
"""The object-branch study of docs/model.md §2.7: its training configs and its summary.

    object_study.py configs BASE.toml OUT     write OUT/<run>.toml for every run below (and
                                              OUT/<run>.stop: the step a shortened run stops at)
    object_study.py summary OUT               the runs' results as JSON on stdout
    object_study.py blind DATA                the centre L1 of image-blind fixed points

Every run is BASE (configs/train/synth-small.toml) with a few keys replaced; `demo` is the
recipe of the committed demo model (the reference code's matching costs).
`summary` reads each OUT/<run>/log.jsonl (and OUT/overfit, scripts/object-study.sh's overfit
check; and OUT/blind.json, the output of `blind`): the mean loss terms of the last 100 steps and
every validation's M-F, detection, C-IoU, mIoU, and instance recall / precision (pooled,
by depth band and per class). `blind` matches fixed points (one median position, a 5 x 10
grid, the best set of 50) to the training split's objects as the matcher does with the
centre cost alone and reports their mean centre L1 (needs numpy and scipy); the rest needs
the standard library only (Python >= 3.11 for tomllib).
"""

import json
import sys
import tomllib
from pathlib import Path

REFERENCE_MATCHER = {"cost_object_class": 3.0, "cost_center": 2.0, "cost_size": 1.0, "cost_angle": 1.0}
CENTRE_MATCHER = {"cost_object_class": 1.0, "cost_center": 10.0, "cost_size": 1.0, "cost_angle": 0.25}
SHORT = {"steps": 500, "eval_every": 250}
LONG = {"steps": 1900, "eval_every": 950}
# car, truck, bus, pedestrian, motorcycle, bicycle: the rare classes up, pedestrians (already
# over-predicted) not.
MILD_CLASS_WEIGHTS = [1.0, 2.5, 2.5, 1.0, 3.0, 3.0]
# Runs stopped after this step (`train --stop-at`, the schedule still that of all their steps).
STOP_AT = {
    "centre-class-weights-950": 950,
    "centre-class-weights-no-object-0.2-950": 950,
    "centre-size-x5-950": 950,
}

# run -> (top-level keys: the duration, {table: {key: value}} replaced in those tables).
RUNS = {
    "demo-500": (SHORT, {"matcher": REFERENCE_MATCHER}),
    "loss-x3-500": (
        SHORT,
        {
            "matcher": REFERENCE_MATCHER,
            "loss": {"object_class": 3.0, "object_center": 6.0, "object_angle": 2.0},
        },
    ),
    "input-224x400-500": (SHORT, {"matcher": REFERENCE_MATCHER, "model": {"input_size": [224, 400]}}),
    "centre-500": (SHORT, {"matcher": CENTRE_MATCHER}),
    "centre-1900": (LONG, {"matcher": CENTRE_MATCHER}),
    "centre-no-object-0.5-1900": (LONG, {"matcher": CENTRE_MATCHER, "loss": {"object_no_object": 0.5}}),
    "centre-class-weights-950": (
        LONG,
        {"matcher": CENTRE_MATCHER, "loss": {"object_class_weights": MILD_CLASS_WEIGHTS}},
    ),
    "centre-class-weights-no-object-0.2-950": (
        LONG,
        {
            "matcher": CENTRE_MATCHER,
            "loss": {"object_class_weights": MILD_CLASS_WEIGHTS, "object_no_object": 0.2},
        },
    ),
    "centre-size-x5-950": (LONG, {"matcher": CENTRE_MATCHER, "loss": {"object_size": 5.0}}),
    "centre-224x400-1900": (LONG, {"matcher": CENTRE_MATCHER, "model": {"input_size": [224, 400]}}),
}


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


def to_toml(cfg):
    lines = [f"{k} = {toml_value(v)}" for k, v in cfg.items() if not isinstance(v, dict)]
    for section, table in cfg.items():
        if isinstance(table, dict):
            lines.append(f"\n[{section}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def configs(base, out):
    cfg = tomllib.loads(Path(base).read_text())
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name, (duration, changes) in RUNS.items():
        run = json.loads(json.dumps(cfg))
        run.update(duration)
        for section, table in changes.items():
            run.setdefault(section, {}).update(table)
        path = out / f"{name}.toml"
        tmp = path.with_suffix(".toml.tmp")
        tmp.write_text(f"# object study run {name} (scripts/object_study.py)\n" + to_toml(run))
        tmp.replace(path)
        stop = path.with_suffix(".stop")
        if name in STOP_AT:
            stop.write_text(f"{STOP_AT[name]}\n")
        elif stop.exists():
            stop.unlink()
        print(name)


def summary(out):
    result = {}
    for name in [*RUNS, "overfit"]:
        log = Path(out) / name / "log.jsonl"
        if not log.exists():
            continue
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        steps = [r for r in rows if r["kind"] == "step"]
        last = max(r["step"] for r in steps)
        tail = [r["loss"] for r in steps if r["step"] > last - 100]
        mean = {k: sum(t[k] for t in tail) / len(tail) for k in tail[0]}
        evals = []
        for e in (r for r in rows if r["kind"] == "eval"):
            o = e["report"]["objects"]
            inst = o["instance"]
            evals.append(
                {
                    "step": e["step"],
                    "m_f": e["m_f"],
                    "detection": e["detection"],
                    "c_iou": e["c_iou"],
                    "miou": e["miou"],
                    "iou": o["iou"],
                    "thresholds": inst["thresholds"],
                    "recall": inst["recall"],
                    "precision": inst["precision"],
                    "recall_by_depth": [
                        {"z": [b["z_min"], b["z_max"]], "recall": b["recall"], "gt": b["gt_objects"]}
                        for b in inst.get("by_depth", [])
                    ],
                    "per_class": [
                        {
                            "class": c["class"],
                            "gt": c["gt_objects"],
                            "predicted": c["pred_objects"],
                            "recall": c["recall"],
                        }
                        for c in inst["per_class"]
                    ],
                }
            )
        result[name] = {
            "last_step": last,
            "median_step_s": sorted(r["step_s"] for r in steps)[len(steps) // 2],
            "loss_last_100_steps": mean,
            "evals": evals,
        }
    blind_file = Path(out) / "blind.json"
    if blind_file.exists():
        result["blind_centre_l1"] = json.loads(blind_file.read_text())
    json.dump(result, sys.stdout, indent=1)
    print()


def blind(data):
    """Centre L1 of fixed points matched to the training objects (needs numpy and scipy)."""
    import numpy as np
    from scipy.optimize import linear_sum_assignment

    objs = []
    for line in (Path(data) / "samples.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["split"] == "train":
            c = [[(o["center"][0] + 25) / 50, (50 - o["center"][1]) / 49] for o in r["scene"]["objects"]]
            objs.append(np.array(c, dtype=float).reshape(-1, 2))

    def matched_l1(points):
        total, n, pulls = 0.0, 0, [[] for _ in points]
        for o in objs:
            if len(o):
                cost = np.abs(points[:, None, :] - o[None]).sum(2)
                rows, cols = linear_sum_assignment(cost)
                total += cost[rows, cols].sum()
                n += len(o)
                for r, c in zip(rows, cols):
                    pulls[r].append(o[c])
        return total / n, pulls

    everything = np.concatenate(objs)
    median = np.abs(everything - np.median(everything, 0)).sum(1).mean()
    cols, rows = 5, 10
    grid = np.array([[0.2 + 0.6 * (i % cols + 0.5) / cols, (i // cols + 0.5) / rows] for i in range(50)])
    grid_l1, _ = matched_l1(grid)
    points = grid.copy()
    for _ in range(30):  # move each point to the mean of what it is matched to
        best, pulls = matched_l1(points)
        points = np.array([np.mean(p, 0) if p else q for p, q in zip(pulls, points)])
    json.dump({"one_median": median, "grid_5x10": grid_l1, "best_50_points": best}, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "configs":
        configs(sys.argv[2], sys.argv[3])
    elif len(sys.argv) == 3 and sys.argv[1] == "summary":
        summary(sys.argv[2])
    elif len(sys.argv) == 3 and sys.argv[1] == "blind":
        blind(sys.argv[2])
    else:
        sys.exit(__doc__)
