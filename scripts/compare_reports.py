#!/usr/bin/env python3
# SPDX-License-Identifier: MIT OR Apache-2.0
"""Compare bevgraph's `eval --json` report with the reference harness's output
(scripts/stsu_reference_metrics.py), value by value, to the last bit.

usage: compare_reports.py OURS.json REFERENCE.json [--tolerance T]

Compares every number the two files share: lanes (M-Pre, M-Rec, M-F, detection, per
threshold precision / recall and raw counts), connectivity (precision, recall, IoU, F, TP,
FP, FN), skipped samples, objects (IoU per class, mIoU, pooled and per-class instance
precision / recall and counts). Exits 1 when any value differs by more than T (default 0:
bit-identical).
"""
import json
import sys


def flatten_common(r):
    """The lane and connectivity values, laid out the same in both reports."""
    out = {"skipped_no_gt": r["skipped_no_gt"]}
    lanes = r.get("lanes", {})
    for k in ("m_precision", "m_recall", "m_f", "detection", "matched_gt", "unmatched_gt"):
        if k in lanes:
            out[f"lanes.{k}"] = lanes[k]
    for k in ("precision", "recall", "tp", "fp", "fn"):
        for i, v in enumerate(lanes.get(k, [])):
            out[f"lanes.{k}[{i}]"] = v
    for k, v in r.get("connectivity", {}).items():
        if isinstance(v, (int, float)):
            out[f"connectivity.{k}"] = v
    obj = r.get("objects")
    if obj:
        for c, v in obj["iou"].items():
            out[f"objects.iou.{c}"] = v
        out["objects.miou"] = obj["miou"]
    return out


def flatten_ours(r):
    out = flatten_common(r)
    obj = r.get("objects")
    if obj:
        inst = obj["instance"]
        for i, t in enumerate(inst["thresholds"]):
            out[f"instance.precision@{t}"] = inst["precision"][i]
            out[f"instance.recall@{t}"] = inst["recall"][i]
            for pc in inst["per_class"]:
                for k in ("precision", "recall", "tp", "fp", "fn"):
                    out[f"instance.{pc['class']}.{k}@{t}"] = pc[k][i]
    return out


def flatten_reference(r):
    out = flatten_common(r)
    obj = r.get("objects")
    if obj:
        inst = obj["instance"]
        for key, v in inst.items():
            if key.startswith(("precision@", "recall@")):
                out[f"instance.{key}"] = v
        for c, d in inst.get("per_class", {}).items():
            for key, v in d.items():
                name, _, t = key.partition("@")
                if name in ("precision", "recall", "tp", "fp", "fn"):
                    out[f"instance.{c}.{name}@{t}"] = v
    return out


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    tol = 0.0
    if "--tolerance" in sys.argv:
        tol = float(sys.argv[sys.argv.index("--tolerance") + 1])
        args = [a for a in args if a != str(sys.argv[sys.argv.index("--tolerance") + 1])]
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    ours = flatten_ours(json.load(open(args[0])))
    ref = flatten_reference(json.load(open(args[1])))
    shared = sorted(set(ours) & set(ref))
    bad = [(k, ours[k], ref[k]) for k in shared if abs(ours[k] - ref[k]) > tol]
    identical = sum(1 for k in shared if ours[k] == ref[k])
    for k, a, b in bad[:40]:
        print(f"DIFFERENT {k}: ours {a!r} reference {b!r}")
    only = sorted(set(ref) - set(ours))
    if only:
        print(f"not compared (reference only): {', '.join(only[:10])}{' ...' if len(only) > 10 else ''}")
    print(f"{len(shared)} values compared: {identical} bit-identical, {len(bad)} beyond tolerance {tol}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
