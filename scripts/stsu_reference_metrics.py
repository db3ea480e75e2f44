#!/usr/bin/env python3
# SPDX-License-Identifier: MIT OR Apache-2.0
# Copyright: the bevgraph authors. This file is our own code; it contains no code of the
# STSU reference implementation.
"""Benchmark peer and exactness oracle: the STSU reference metrics on bevgraph scene files.

What it does
------------
Reads a ground-truth and a prediction file in bevgraph's scene JSON Lines format (metres in
the camera BEV frame, docs/formats.md §1), pairs the samples by ``token`` (in the order of
the GT file), builds for every sample exactly the inputs that the reference validation loop
(``evaluate`` in the reference's ``train_tr.py``) hands to the reference metric code, and
runs THE REFERENCE CODE ITSELF on them:

* ``src.utils.visualise.hausdorff_match(out, targets)`` (the one-GT-per-estimate matching),
* ``src.utils.confusion.BinaryConfusionMatrix(1, n_classes).update(out, haus_gt, haus_idx,
  targets, static=True)`` inside ``try/except Exception`` (an exception skips the whole
  sample, objects included, like the reference loop's ``continue``),
* ``update(out_objects, None, None, targets, static=False)`` for the objects (in
  ``try/except`` like the reference's ``validator_tr.py``; ``train_tr.py`` has no try there),
* ``get_res_dict`` once at the end,

and prints the results under bevgraph's keys, every float as Python's ``repr`` (shortest
round-trip), so that bevgraph's own evaluation can be compared with it to the last digit.

The reference code is NOT part of this repository and is not copied here: the script imports
it at run time from the checkout given with ``--stsu-repo`` (a clone of the public GitHub
repository ybarancan/STSU; only ``src/`` is read).

Inputs built per sample (u = (x + 25) / 50, v = (50 - z) / 49, computed exactly so, float64)
--------------------------------------------------------------------------------------------
* estimates: predicted lanes with ``score > 0.3`` (``get_selected_estimates`` keeps
  ``probs[:, 1] > thresh`` with thresh 0.3 in validation), in file order;
  ``out['boxes']`` = their control points (n, K, 2); ``out['interpolated_points']`` =
  ``bezier.interpolate_bezier(boxes[k], 100)`` (the reference's own function);
  ``out['assoc']`` = the prediction's ``association`` restricted to the kept lanes (the
  reference network computes it over the kept lanes only), or, without ``association``, the
  prediction's ``edges`` as 1.0 and 0.0 elsewhere.
* ``targets['control_points']``: GT control points flattened to (M, 2K) (shape (0, 6) for a
  sample without GT lanes); ``targets['con_matrix']``: (M, M) float64, 1.0 at ``[i, j]`` for
  every GT edge; ``targets['bev_mask']``: one channel per scored object class (the union of
  that class's GT boxes, each drawn with the reference's ``confusion.render_polygon``, the
  function that draws the estimates) plus a last visibility channel of ones (our scene files
  carry no visibility mask). ``--gt-masks labels`` draws them instead the way the reference's
  label PNGs are drawn and loaded, which lands one grid row farther (see
  ``render_label_mask``); the instance GT masks are drawn by the reference code itself from
  ``obj_corners`` either way.
* objects: predictions with ``score >= 0.3`` (``get_selected_objects``' ``>= thresh``);
  ``out['corners']`` (k, 4, 2) in (u, v), ``out['probs']`` a one-hot of the class with a last
  all-zero no-object column, ``out['nms_keep_ind']`` = arange(k); ``targets['obj_corners']``
  (N, 9): 4 corners (u, v) flattened + class index. Corners of a box: centre
  +-(length/2)(cos yaw, sin yaw) +-(width/2)(-sin yaw, cos yaw) in metres, in the cyclic order
  (+,+), (+,-), (-,-), (-,+), then converted to (u, v). Objects of the ignored classes
  (trailer, construction_vehicle) are dropped from GT and predictions: the reference scores
  each class on its own, so this equals an 8-class run read for the 6 scored classes.

Samples without GT lanes: the reference's nuScenes loader never delivers them (its
``load_line_labels`` returns ``problem=True`` when no lane is kept, the collate function
returns ``(None, None, True)`` and the loop ``continue``s). Here they go through the same
reference calls and always raise (``IndexError`` in ``update`` when nothing is kept,
``ValueError`` from ``argmin`` in ``hausdorff_match`` otherwise) before anything is
accumulated, so they are skipped, objects included, and counted in ``skipped_no_gt``.

Output (fractions in [0, 1], all values read from the reference's accumulators)
-------------------------------------------------------------------------------
``samples`` (GT samples read), ``evaluated``, ``skipped_no_gt``, ``skipped_other``;
``lanes``: m_precision, m_recall, m_f, detection, thresholds, precision[10], recall[10] and
the raw tp/fp/fn[10], matched_gt, unmatched_gt; ``connectivity``: precision, recall, iou, f,
tp, fp, fn; ``objects`` (dilation 0 only): ``iou`` per class (the reference's
``object_seg_miou[:, 0]``), ``miou`` (plain mean of those over the scored classes, zeros of
absent classes included), ``seg_counts``, and ``instance``. The reference reports instance
precision / recall only PER CLASS (arrays ``object_instance_{precision,recall}_0_{t}``):
those are under ``instance.per_class`` with their tp/fp/fn; ``instance["precision@t"]`` /
``["recall@t"]`` apply the reference's formula (``tp / (tp + fp + 0.001)``) to the counts
summed over classes (micro); ``mean_precision@t`` / ``mean_recall@t`` are the means of the
per-class values. ``update_exceptions`` counts object updates that raised (their partial
counts stay, as in validator_tr.py).

Stand-ins (so that torch and friends need not be installed)
-----------------------------------------------------------
Before importing the reference code, minimal stand-in modules are put into ``sys.modules``
for ``torch`` and ``torchvision`` (always), and for ``matplotlib``, ``PIL`` and
``nuscenes`` (only when they do not import). They exist only so that the reference modules
import; the metric code paths used here touch none of them (``targets`` values are small
wrappers whose ``.cpu()`` / ``.detach()`` return themselves and ``.numpy()`` the array).
Calling anything of a stand-in raises ``StandInUsed``, which derives from ``BaseException``
so that the reference's ``except Exception`` cannot turn it into a silent skip.
``collections.Iterable`` (removed in Python 3.10, imported by the reference's
``src/utils/geometry.py``) is aliased to ``collections.abc.Iterable``.

Install (outside the repository)::

    python3 -m venv /work/venv-peer
    /work/venv-peer/bin/pip install numpy scipy opencv-python-headless

Usage::

    python3 scripts/stsu_reference_metrics.py --stsu-repo DIR --gt gt.jsonl --pred pred.jsonl \\
        [--json out.json] [--time] [--no-objects] [--float32] [--gt-masks confusion|labels]

The JSON result goes to stdout (and to ``--json``); warnings and the ``--time`` line go to
stderr.
"""

from __future__ import annotations

import argparse
import collections
import collections.abc
import importlib
import json
import math
import os
import sys
import time
import types
import warnings

import numpy as np

# ---------------------------------------------------------------------------------------
# Protocol constants (stsu-v1, as in the reference validation loop)
# ---------------------------------------------------------------------------------------
LANE_SCORE_THRESHOLD = 0.3  # estimates kept when score > this (get_selected_estimates)
OBJECT_SCORE_THRESHOLD = 0.3  # objects kept when score >= this (get_selected_objects)
N_INTERPOLATE = 100
GRID = (196, 200)  # rows, columns
CLASSES = ["car", "truck", "bus", "pedestrian", "motorcycle", "bicycle"]
IGNORED_CLASSES = ["trailer", "construction_vehicle"]


def to_uv(x: float, z: float) -> tuple[float, float]:
    """Metres in the camera BEV frame to the reference's normalised coordinates."""
    return (x + 25.0) / 50.0, (50.0 - z) / 49.0


# ---------------------------------------------------------------------------------------
# Stand-ins for heavy modules
# ---------------------------------------------------------------------------------------
class StandInUsed(BaseException):
    """Raised when the reference code actually uses a stand-in (never expected)."""


def _stand_in_callable(qualname: str):
    def f(*_a, **_k):
        raise StandInUsed(f"stand-in {qualname} was called; install the real package")

    f.__qualname__ = f.__name__ = qualname.rsplit(".", 1)[-1]
    return f


def _stand_in_module(name: str, attrs: dict | None = None) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__dict__["__stand_in__"] = True
    for k, v in (attrs or {}).items():
        setattr(mod, k, v)

    def __getattr__(attr):  # PEP 562: anything else is a callable that refuses to run
        if attr.startswith("__"):
            raise AttributeError(attr)
        return _stand_in_callable(f"{name}.{attr}")

    mod.__getattr__ = __getattr__
    sys.modules[name] = mod
    parent, _, child = name.rpartition(".")
    if parent and parent in sys.modules:
        setattr(sys.modules[parent], child, mod)
    return mod


def _install_stand_ins() -> list[str]:
    stood_in = []
    if not hasattr(collections, "Iterable"):
        collections.Iterable = collections.abc.Iterable  # type: ignore[attr-defined]

    # torch: always a stand-in (the metric code calls only .cpu()/.numpy() on our wrappers).
    class _Tensor:  # placeholder type
        def __init__(self, *_a, **_k):
            raise StandInUsed("stand-in torch.Tensor was constructed")

    _stand_in_module("torch", {"Tensor": _Tensor})
    _stand_in_module("torch.nn")
    _stand_in_module("torch.nn.functional")
    _stand_in_module("torchvision")
    _stand_in_module("torchvision.ops")
    _stand_in_module("torchvision.ops.boxes")
    stood_in += ["torch", "torchvision"]

    def try_real(name: str) -> bool:
        try:
            importlib.import_module(name)
            return True
        except Exception:  # noqa: BLE001 - any failure means: use a stand-in
            for k in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
                del sys.modules[k]
            return False

    if not (try_real("matplotlib") and try_real("matplotlib.pyplot")):
        _stand_in_module("matplotlib", {"use": lambda *_a, **_k: None})
        _stand_in_module("matplotlib.cm")
        _stand_in_module("matplotlib.pyplot")
        _stand_in_module("matplotlib.patches")
        # visualise.py evaluates colors.to_rgb('C0'..'C7') at import (display colours only).
        _stand_in_module("matplotlib.colors", {"to_rgb": lambda _c: (0.0, 0.0, 0.0)})
        stood_in.append("matplotlib")
    if not try_real("PIL.Image"):
        _stand_in_module("PIL")
        _stand_in_module("PIL.Image")
        stood_in.append("PIL")
    if not try_real("nuscenes.eval.common.utils"):
        _stand_in_module("nuscenes")
        _stand_in_module("nuscenes.eval")
        _stand_in_module("nuscenes.eval.common")
        _stand_in_module("nuscenes.eval.common.utils")
        stood_in.append("nuscenes")
    return stood_in


def load_reference(repo: str):
    """Import the reference modules from the user's checkout."""
    repo = os.path.abspath(repo)
    for rel in ("src/utils/confusion.py", "src/utils/visualise.py", "src/utils/bezier.py"):
        if not os.path.isfile(os.path.join(repo, rel)):
            sys.exit(f"error: {repo} is not a checkout of the STSU reference code (no {rel})")
    stood_in = _install_stand_ins()
    sys.path.insert(0, repo)
    import logging

    logging.getLogger().setLevel(logging.CRITICAL)  # the reference logs at ERROR level
    confusion = importlib.import_module("src.utils.confusion")
    visualise = importlib.import_module("src.utils.visualise")
    bezier = importlib.import_module("src.utils.bezier")
    return confusion, visualise, bezier, stood_in


class _T:
    """What the reference calls on a target tensor: .cpu(), .detach(), .numpy(), [i]."""

    __slots__ = ("_a",)

    def __init__(self, a):
        self._a = a

    def cpu(self):
        return self

    def detach(self):
        return self

    def numpy(self):
        return self._a

    def __getitem__(self, i):
        return _T(self._a[i])

    def __len__(self):
        return len(self._a)


# ---------------------------------------------------------------------------------------
# Reading scene files
# ---------------------------------------------------------------------------------------
def read_jsonl(path: str) -> list[dict]:
    scenes = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                scenes.append(json.loads(line))
            except json.JSONDecodeError as e:
                sys.exit(f"error: {path}:{n}: {e}")
    return scenes


def lane_uv(lane: dict) -> list[list[float]]:
    return [list(to_uv(float(p[0]), float(p[1]))) for p in lane["points"]]


def box_corners_m(obj: dict) -> np.ndarray:
    """The 4 corners of a box in metres (x, z), in cyclic order."""
    cx, cz = float(obj["center"][0]), float(obj["center"][1])
    hl, hw = float(obj["length"]) / 2.0, float(obj["width"]) / 2.0
    c, s = math.cos(float(obj["yaw"])), math.sin(float(obj["yaw"]))
    lx, lz = hl * c, hl * s  # half long side
    wx, wz = -hw * s, hw * c  # half short side
    return np.array([
        (cx + lx + wx, cz + lz + wz),
        (cx + lx - wx, cz + lz - wz),
        (cx - lx - wx, cz - lz - wz),
        (cx - lx + wx, cz - lz + wz),
    ], dtype=np.float64)


def box_corners_uv(obj: dict) -> np.ndarray:
    return np.array([to_uv(x, z) for x, z in box_corners_m(obj)], dtype=np.float64)


def render_label_mask(mask: np.ndarray, corners_m: np.ndarray, cv2) -> None:
    """Draw a GT box the way the reference's label PNGs are made and loaded (our code).

    The labels are drawn on a grid whose row 0 is the NEAR edge: vertex (col, row) =
    round(((x, z) - (-25, 1)) / 0.25); the loader then flips the rows. That puts a box one
    row FARTHER (row 199 - round(4 z)) than confusion.py's render_polygon (row round(200 - 4 z)).
    """
    m = np.zeros(GRID, dtype=np.uint8)
    poly = np.round((corners_m - np.array([-25.0, 1.0])) / 0.25).astype(np.int32)
    cv2.fillConvexPoly(m, np.ascontiguousarray(poly), 1)
    np.maximum(mask, np.flipud(m), out=mask)


class Prepared:
    """One sample's reference inputs."""

    __slots__ = ("token", "n_gt", "out", "targets", "out_objects")


def prepare(gt: dict, pred: dict, bezier, confusion, classes, ignored, objects: bool,
            dtype, gt_masks: str = "confusion") -> Prepared:
    p = Prepared()
    p.token = gt.get("token")
    # ---- ground truth lanes
    gt_lanes = gt.get("lanes") or []
    gt_cp = [lane_uv(lane) for lane in gt_lanes]
    ks = {len(c) for c in gt_cp}
    if len(ks) > 1:
        raise ValueError(f"sample {p.token}: GT lanes with different numbers of control points")
    k = ks.pop() if ks else 3
    m = len(gt_cp)
    control_points = np.array(gt_cp, dtype=np.float64).reshape(m, 2 * k).astype(dtype)
    con = np.zeros((m, m), dtype=np.float64)
    for i, j in gt.get("edges") or []:
        con[int(i), int(j)] = 1.0
    p.n_gt = m

    # ---- estimated lanes
    lanes = pred.get("lanes") or []
    kept = [i for i, lane in enumerate(lanes) if float(lane["score"]) > LANE_SCORE_THRESHOLD]
    out: dict = {}
    if kept:
        boxes = np.array([lane_uv(lanes[i]) for i in kept], dtype=np.float64).astype(dtype)
        if "association" in pred and pred["association"] is not None:
            full = np.array(pred["association"], dtype=np.float64)
            if full.shape != (len(lanes), len(lanes)):
                raise ValueError(f"sample {p.token}: association is {full.shape}, "
                                 f"expected {(len(lanes), len(lanes))}")
        else:
            full = np.zeros((len(lanes), len(lanes)), dtype=np.float64)
            for i, j in pred.get("edges") or []:
                full[int(i), int(j)] = 1.0
        idx = np.array(kept)
        assoc = full[np.ix_(idx, idx)].astype(dtype)
        out["boxes"] = boxes
        out["interpolated_points"] = [np.copy(bezier.interpolate_bezier(boxes[n], N_INTERPOLATE))
                                      for n in range(len(kept))]
        out["assoc"] = assoc
    else:  # what get_selected_estimates returns when nothing is kept
        out["boxes"] = []
        out["interpolated_points"] = []
        out["assoc"] = []

    targets = {"control_points": _T(control_points), "con_matrix": _T(con)}

    # ---- objects
    nc = len(classes)
    cls_index = {c: n for n, c in enumerate(classes)}

    def class_of(o):
        c = o["class"]
        if c in cls_index:
            return cls_index[c]
        if c in ignored:
            return None
        raise ValueError(f"sample {p.token}: unknown object class {c!r}")

    if objects:
        bev = np.zeros((nc + 1,) + GRID, dtype=np.float32)
        bev[-1] = 1.0
        rows = []
        for o in gt.get("objects") or []:
            c = class_of(o)
            if c is None:
                continue
            corners = box_corners_uv(o).astype(dtype)
            if gt_masks == "labels":
                render_label_mask(bev[c], box_corners_m(o), confusion.cv2)
            else:
                confusion.render_polygon(bev[c], corners, list(GRID))
            rows.append(np.concatenate([corners.reshape(-1), [float(c)]]))
        obj_corners = (np.array(rows, dtype=np.float64).astype(dtype) if rows
                       else np.zeros((0,), dtype=dtype))
        targets["obj_corners"] = _T(obj_corners)
        est_corners, est_probs = [], []
        for o in pred.get("objects") or []:
            if not float(o.get("score", 1.0)) >= OBJECT_SCORE_THRESHOLD:
                continue
            c = class_of(o)
            if c is None:
                continue
            est_corners.append(box_corners_uv(o))
            pr = np.zeros(nc + 1, dtype=np.float64)
            pr[c] = 1.0
            est_probs.append(pr)
        p.out_objects = {
            "corners": (np.array(est_corners, dtype=np.float64).astype(dtype) if est_corners
                        else np.zeros((0, 4, 2), dtype=dtype)),
            "probs": (np.array(est_probs) if est_probs else np.zeros((0, nc + 1))),
            "nms_keep_ind": np.arange(len(est_corners)),
        }
    else:
        bev = np.ones((1,) + GRID, dtype=np.float32)
        p.out_objects = None
    targets["bev_mask"] = _T(bev)
    p.out = out
    p.targets = targets
    return p


# ---------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------
def _num(x):
    """numpy scalar to a JSON number; integral counts to int, floats kept exact."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    f = float(x)
    return f


def _count(x):
    f = float(x)
    return int(f) if f.is_integer() else f


def results(cm, classes, n_samples, skipped_no_gt, skipped_other, obj_exceptions,
            objects: bool) -> dict:
    static, obj = cm.get_res_dict
    steps = list(cm.static_steps)
    res = {
        "samples": n_samples,
        "evaluated": n_samples - skipped_no_gt - skipped_other,
        "skipped_no_gt": skipped_no_gt,
        "skipped_other": skipped_other,
        "lanes": {
            "m_precision": _num(static["mean_pre"]),
            "m_recall": _num(static["mean_recall"]),
            "m_f": _num(static["mean_f_score"]),
            "detection": _num(static["detection_ratio"]),
            "thresholds": [float(s) for s in steps],
            "precision": [_num(static["precision_" + str(s)]) for s in steps],
            "recall": [_num(static["recall_" + str(s)]) for s in steps],
            "tp": [_count(v) for v in cm.static_pr_tp],
            "fp": [_count(v) for v in cm.static_pr_fp],
            "fn": [_count(v) for v in cm.static_pr_fn],
            "matched_gt": _count(cm.matched_gt),
            "unmatched_gt": _count(cm.unmatched_gt),
        },
        "connectivity": {
            "precision": _num(static["assoc_precision"]),
            "recall": _num(static["assoc_recall"]),
            "iou": _num(static["assoc_iou"]),
            "f": _num(static["assoc_f"]),
            "tp": _count(cm.assoc_tp),
            "fp": _count(cm.assoc_fp),
            "fn": _count(cm.assoc_fn),
        },
    }
    if objects:
        d = 0  # dilation 0 (column 0 of the seg arrays, key '0' of the instance dicts)
        seg_iou = obj["object_seg_miou"][:, d]
        limits = list(cm.obj_intersect_limits)
        inst: dict = {}
        tp_d, fp_d, fn_d = (cm.object_tp_dict[str(d)], cm.object_fp_dict[str(d)],
                            cm.object_fn_dict[str(d)])
        # Summed over classes (micro): the same formula as the reference's per-class value,
        # applied to the class sums of TP, FP, FN.
        for k, t in enumerate(limits):
            tp, fp, fn = float(np.sum(tp_d[k])), float(np.sum(fp_d[k])), float(np.sum(fn_d[k]))
            inst[f"precision@{t}"] = tp / (tp + fp + 0.001)
            inst[f"recall@{t}"] = tp / (tp + fn + 0.001)
        # The reference's own report: one value per class.
        per_class = {}
        for c, name in enumerate(classes):
            e: dict = {}
            for k, t in enumerate(limits):
                key = f"_{d}_{t}"
                e[f"precision@{t}"] = _num(obj["object_instance_precision" + key][c])
                e[f"recall@{t}"] = _num(obj["object_instance_recall" + key][c])
                e[f"tp@{t}"] = _count(tp_d[k][c])
                e[f"fp@{t}"] = _count(fp_d[k][c])
                e[f"fn@{t}"] = _count(fn_d[k][c])
            per_class[name] = e
        inst["per_class"] = per_class
        # Mean over classes of the reference's per-class values.
        for k, t in enumerate(limits):
            key = f"_{d}_{t}"
            inst[f"mean_precision@{t}"] = _num(np.mean(obj["object_instance_precision" + key]))
            inst[f"mean_recall@{t}"] = _num(np.mean(obj["object_instance_recall" + key]))
        res["objects"] = {
            "iou": {name: _num(seg_iou[c]) for c, name in enumerate(classes)},
            "miou": _num(np.mean(seg_iou)),
            "seg_counts": {name: {"tp": _count(cm.seg_object_tp[c, d]),
                                  "fp": _count(cm.seg_object_fp[c, d]),
                                  "fn": _count(cm.seg_object_fn[c, d])}
                           for c, name in enumerate(classes)},
            "instance": inst,
            "update_exceptions": obj_exceptions,
        }
    return res


# ---------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--stsu-repo", required=True,
                    help="a checkout of the STSU reference code (its src/ is imported)")
    ap.add_argument("--gt", required=True, help="ground-truth scenes (JSON Lines)")
    ap.add_argument("--pred", required=True, help="predicted scenes (JSON Lines)")
    ap.add_argument("--json", help="also write the result here")
    ap.add_argument("--time", action="store_true",
                    help="time the metric work (matching + update + get_res_dict)")
    ap.add_argument("--no-objects", action="store_true", help="lanes and connectivity only")
    ap.add_argument("--float32", action="store_true",
                    help="hold control points, association and corners in float32, as the "
                         "reference network and data loader do (default float64)")
    ap.add_argument("--gt-masks", choices=["confusion", "labels"], default="confusion",
                    help="how the GT class masks (bev_mask) are drawn: 'confusion' = the "
                         "reference's confusion.render_polygon, as the estimates are; 'labels' "
                         "= as the reference's label PNGs (one row farther, see "
                         "render_label_mask)")
    ap.add_argument("--classes", default=",".join(CLASSES),
                    help="scored object classes, in order (default: %(default)s)")
    ap.add_argument("--ignored-classes", default=",".join(IGNORED_CLASSES),
                    help="object classes dropped from both files (default: %(default)s)")
    ap.add_argument("--quiet", action="store_true", help="no per-sample warnings")
    args = ap.parse_args(argv)

    confusion, visualise, bezier, stood_in = load_reference(args.stsu_repo)
    classes = [c for c in args.classes.split(",") if c]
    ignored = {c for c in args.ignored_classes.split(",") if c}
    objects = not args.no_objects
    dtype = np.float32 if args.float32 else np.float64

    def warn(msg):
        if not args.quiet:
            print(f"warning: {msg}", file=sys.stderr)

    print(f"stand-ins: {', '.join(stood_in)}", file=sys.stderr)

    gts = read_jsonl(args.gt)
    preds = read_jsonl(args.pred)
    pred_by_token: dict = {}
    for s in preds:
        if s.get("token") in pred_by_token:
            sys.exit(f"error: {args.pred}: token {s.get('token')!r} appears twice")
        pred_by_token[s.get("token")] = s
    gt_tokens = set()
    for s in gts:
        if s.get("token") in gt_tokens:
            sys.exit(f"error: {args.gt}: token {s.get('token')!r} appears twice")
        gt_tokens.add(s.get("token"))
    extra = [t for t in pred_by_token if t not in gt_tokens]
    if extra:
        warn(f"{len(extra)} prediction(s) without a GT sample are ignored")

    pairs = []
    missing = 0
    for g in gts:
        pr = pred_by_token.get(g.get("token"))
        if pr is None:
            missing += 1
            pr = {"token": g.get("token"), "lanes": [], "edges": [], "objects": []}
        pairs.append((g, pr))
    if missing:
        warn(f"{missing} GT sample(s) without a prediction are scored as empty predictions")

    cm = confusion.BinaryConfusionMatrix(1, len(classes))
    skipped_no_gt = skipped_other = obj_exceptions = 0
    t_lanes = t_obj = t_prep = 0.0
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        for g, pr in pairs:
            # Input preparation (conversion, interpolation, GT masks): not timed as metric
            # work; one sample at a time, as the masks take 1 MiB per sample.
            t0 = time.perf_counter()
            p = prepare(g, pr, bezier, confusion, classes, ignored, objects, dtype,
                        args.gt_masks)
            t_prep += time.perf_counter() - t0
            t0 = time.perf_counter()
            try:
                # The reference calls hausdorff_match just before its try block; it can only
                # raise here for a sample without GT lanes (empty argmin), which the
                # reference's data loader never delivers (see the module docstring).
                _dist, haus_idx, haus_gt = visualise.hausdorff_match(p.out, p.targets)
                cm.update(p.out, haus_gt, haus_idx, p.targets, static=True)
            except Exception as e:  # noqa: BLE001 - exactly the reference loop's behaviour
                t_lanes += time.perf_counter() - t0
                if p.n_gt == 0:
                    skipped_no_gt += 1
                else:
                    skipped_other += 1
                    warn(f"sample {p.token}: reference update raised "
                         f"{type(e).__name__}: {e}; sample skipped")
                continue
            t1 = time.perf_counter()
            t_lanes += t1 - t0
            if objects:
                try:
                    cm.update(p.out_objects, None, None, p.targets, static=False)
                except Exception as e:  # noqa: BLE001 - validator_tr.py's behaviour
                    obj_exceptions += 1
                    warn(f"sample {p.token}: reference object update raised "
                         f"{type(e).__name__}: {e} (counts already added stay)")
                t_obj += time.perf_counter() - t1
        t0 = time.perf_counter()
        res = results(cm, classes, len(pairs), skipped_no_gt, skipped_other,
                      obj_exceptions, objects)
        t_res = time.perf_counter() - t0

    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    if args.time:
        total = t_lanes + t_obj + t_res
        n = len(pairs)
        print(f"reference metric time: {total:.3f} s for {n} samples "
              f"({n / total if total > 0 else float('inf'):.1f} samples/s)", file=sys.stderr)
        print(f"  lanes (hausdorff_match + update static): {t_lanes:.3f} s; "
              f"objects (update static=False): {t_obj:.3f} s; get_res_dict: {t_res:.4f} s; "
              f"not timed: input preparation {t_prep:.3f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
