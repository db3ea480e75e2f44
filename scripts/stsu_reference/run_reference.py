# SPDX-License-Identifier: MIT OR Apache-2.0
"""Runs the STSU reference network (github.com/ybarancan/STSU, a checkout given with
--stsu-repo) as its validator does, for bevgraph's parity check
(scripts/stsu_reference_parity.sh, docs/model.md §4).

It builds the published configuration (the argparse defaults and `large_parameters` of its
train_tr.py) with seeded random weights, makes those weights informative (batch-norm
statistics measured on the input images; the decoder's attention sharpened and the heads'
last layers spread so that queries differ; the detection and association heads' last
biases placed so that some lanes, objects and successor pairs pass the thresholds, each
score at least MARGIN from its threshold), takes one AdamW step so that the optimizer has
state, and saves the checkpoint exactly as train_tr.py's save_checkpoint does. Then, per
input, it runs the forward pass and the post-processing of validator_tr.py
(thresh_and_assoc_estimates, PostProcess, get_selected_estimates, get_selected_objects,
and refine_obj_seg where an object is kept) and writes every output tensor (safetensors; the same network in float64 beside it, to
show how far float32 rounding alone moves them), the selected lanes and objects (JSON) and
a small fixture for CI (fixture.json).

No code of the reference is copied here: its modules are imported from the checkout. What
it needs that this machine lacks is stubbed at run time: `.cuda()` is the identity (CPU
PyTorch), `collections.Iterable` (removed in Python 3.10) points at collections.abc, and
the torchvision and nuScenes devkit imports of modules the network does not use are empty
modules, and matplotlib's `cm.get_cmap` (moved in 3.9) is the colormap registry's.

usage: run_reference.py --stsu-repo DIR --out DIR [--seed N] [--bench-runs N] INPUT...
  INPUT is NAME=IMAGE,fx,fy,cx,cy,left (left 0 or 1; intrinsics in pixels of IMAGE)
"""

import argparse
import collections
import collections.abc
import json
import os
import sys
import types

import numpy as np

MARGIN = 0.0005
LANE_THRESH = 0.3
OBJECT_THRESH = 0.3
ASSOC_THRESH = 0.4
ASSOC_MERGE = 0.5
LANES_KEPT = 14
ATTENTION_SHARPENING = 8.0
HEAD_SPREAD = 10.0
ASSOC_SPREAD = 40.0
# The refinement decoder's last convolution: a random decoder's 9 probabilities hardly vary
# (standard deviation 0.01 per class); spread, they do.
REFINE_SPREAD = 30.0
OBJECTS_KEPT = 10


def stub_modules():
    """Empty stand-ins for imports the network does not use (see the module doc)."""
    collections.Iterable = collections.abc.Iterable
    tv = types.ModuleType("torchvision")
    # misc.py compares float(__version__[:3]) with 0.7 to pick old code paths.
    tv.__version__ = "0.7.0"
    tv._is_tracing = lambda: False
    tv.models = types.ModuleType("torchvision.models")
    tv.ops = types.ModuleType("torchvision.ops")
    tv.ops.boxes = types.ModuleType("torchvision.ops.boxes")
    tv.ops.boxes.box_area = lambda boxes: (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    tv.ops.misc = types.ModuleType("torchvision.ops.misc")
    for name, mod in [
        ("torchvision", tv),
        ("torchvision.models", tv.models),
        ("torchvision.ops", tv.ops),
        ("torchvision.ops.boxes", tv.ops.boxes),
        ("torchvision.ops.misc", tv.ops.misc),
    ]:
        sys.modules[name] = mod
    utils = types.ModuleType("nuscenes.eval.common.utils")
    for name in ["center_distance", "scale_iou", "yaw_diff", "velocity_l2", "attr_acc", "cummean"]:
        setattr(utils, name, None)
    for name in ["nuscenes", "nuscenes.eval", "nuscenes.eval.common"]:
        sys.modules[name] = types.ModuleType(name)
    sys.modules["nuscenes.eval.common.utils"] = utils
    # matplotlib 3.9 moved cm.get_cmap to the colormaps registry.
    import matplotlib
    import matplotlib.cm

    if not hasattr(matplotlib.cm, "get_cmap"):
        matplotlib.cm.get_cmap = matplotlib.colormaps.get_cmap


def reference_args():
    """The argparse defaults of train_tr.py / validator_tr.py that build() reads."""
    return argparse.Namespace(
        hidden_dim=256, dim_feedforward=512, dropout=0.1, nheads=4, enc_layers=4, dec_layers=4,
        pre_norm=False, num_queries=100, aux_loss=True, position_embedding="sine",
        split_pe=True, bev_pe=True, abs_bev=True, only_bev_pe=False, object_refinement=True,
        objects=True, num_object_queries=100, num_object_classes=8, num_spline_points=3,
        apply_poly_loss=True, device="cpu",
        set_cost_class=2, set_cost_bbox=1, set_cost_end=1, set_cost_giou=1,
        set_obj_cost_class=3, set_obj_cost_center=2, set_obj_cost_len=1, set_obj_cost_orient=1,
        set_obj_cost_image_center=2,
        detection_loss_coef=3, object_detection_loss_coef=3, object_center_loss_coef=3,
        object_len_loss_coef=1, object_orient_loss_coef=2, object_refine_loss_coef=1,
        bbox_loss_coef=3, polyline_loss_coef=3, endpoints_loss_coef=1, assoc_loss_coef=2,
        loss_end_match_coef=1, eos_coef=0.3, object_eos_coef=0.1,
        lr=1e-5, lr_backbone=1e-5, weight_decay=1e-4, lr_drop=50,
    )


def large_parameters():
    return dict(
        hidden_dim=256, dim_feedforward=512,
        class_embed_dim=256, class_embed_num=3, box_embed_dim=256, box_embed_num=3,
        endpoint_embed_dim=256, endpoint_embed_num=3, assoc_embed_dim=256,
        assoc_embed_last_dim=128, assoc_embed_num=3, assoc_classifier_dim=256,
        assoc_classifier_num=3,
    )


def load_input(spec):
    """NAME=IMAGE,fx,fy,cx,cy,left -> (name, image [1,3,448,800], calib [3,3], left)."""
    import cv2
    import torch
    from PIL import Image

    name, rest = spec.split("=", 1)
    path, fx, fy, cx, cy, left = rest.rsplit(",", 5)
    img = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32)
    h, w = img.shape[:2]
    # The reference's nuScenes loader: cv2.resize on float32, then x / 255 * 2 - 1.
    resized = cv2.resize(img, (800, 448), interpolation=cv2.INTER_LINEAR)
    x = torch.tensor(resized / 255 * 2 - 1, dtype=torch.float32).permute(2, 0, 1).unsqueeze(0)
    calib = np.array([[float(fx), 0, float(cx)], [0, float(fy), float(cy)], [0, 0, 1]], np.float32)
    calib[0] *= np.float32(800 / w)
    calib[1] *= np.float32(448 / h)
    return name, x, torch.tensor(calib), left.strip() == "1"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stsu-repo", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bench-runs", type=int, default=0,
                    help="also time the forward pass at batch 1 (median of N runs) into bench.json")
    ap.add_argument("inputs", nargs="+")
    a = ap.parse_args()

    stub_modules()
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    torch.Tensor.cuda = lambda self, *args, **kwargs: self
    nn.Module.cuda = lambda self, *args, **kwargs: self
    torch.set_num_threads(int(os.environ.get("TORCH_THREADS", "2")))
    sys.path.insert(0, os.path.abspath(a.stsu_repo))
    from src.detr.detr import build  # noqa: E402
    from src.utils import visualise as vis_tools  # noqa: E402

    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    config = argparse.Namespace(map_resolution=0.25, map_extents=[-25.0, 1.0, 25.0, 50.0], gpus=[])
    args = reference_args()
    model, criterion, postprocessors = build(args, config, large_parameters())
    inputs = [load_input(s) for s in a.inputs]

    # One optimizer step as train_tr.py's optimizer takes it (AdamW, two parameter
    # groups, StepLR), so that the saved optimizer and scheduler have state.
    param_dicts = [
        {"params": [p for n, p in model.named_parameters() if "backbone" not in n and p.requires_grad]},
        {"params": [p for n, p in model.named_parameters() if "backbone" in n and p.requires_grad],
         "lr": args.lr_backbone},
    ]
    optimizer = torch.optim.AdamW(param_dicts, lr=args.lr, weight_decay=args.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, args.lr_drop)
    # (In eval mode: a training-mode batch norm refuses the ASPP's 1 x 1 pooled map of a
    # single image, and the reference trains with batch 1 only through its own tricks.)
    model.eval()
    _, x0, calib0, left0 = inputs[0]
    out = model(x0, calib0, left0)
    loss = out["pred_logits"].square().mean() + out["obj_boxes"].mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    scheduler.step()

    # Batch-norm statistics of the images themselves, so that 65 layers of random weights
    # neither vanish nor explode: every batch norm is in the backbone (`SPPNet`), which
    # runs once in training mode on all the images as one batch (cumulative averages).
    if len(inputs) < 2:
        raise SystemExit("give at least two inputs (batch-norm statistics need a batch)")
    spp = model.backbone[0]
    for m in spp.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None
    spp.train()
    with torch.no_grad():
        spp(torch.cat([x for _, x, _, _ in inputs], 0))
    model.eval()

    # Random attention weights attend almost uniformly, so every query would decode to
    # the mean of the memory and score the same: sharpen the decoder's attention (its
    # query and key projections) and spread the head outputs, then place the last biases
    # of the detection heads.
    with torch.no_grad():
        d = args.hidden_dim
        for layer in model.transformer.decoder.layers:
            for att in (layer.self_attn, layer.multihead_attn):
                att.in_proj_weight[: 2 * d].mul_(ATTENTION_SHARPENING)
        model.class_embed.layers[-1].weight.mul_(HEAD_SPREAD)
        model.object8_class_net.layers[-1].weight.mul_(HEAD_SPREAD)
        model.association_classifier.layers[-1].weight.mul_(ASSOC_SPREAD)
        model.coord_refiner.pred2.weight.mul_(REFINE_SPREAD)
        calibrate(model, inputs, F)

    ckpt = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": 1,
        "iteration": 1,
        "best_iou": 0.0,
    }
    os.makedirs(a.out, exist_ok=True)
    torch.save(ckpt, os.path.join(a.out, "transformer.pth"))
    manifest = [
        {"key": k, "dtype": str(v.dtype).replace("torch.", ""), "shape": list(v.shape)}
        for k, v in model.state_dict().items()
    ]
    with open(os.path.join(a.out, "state_dict.json"), "w") as f:
        json.dump(manifest, f, indent=0)

    from safetensors.torch import save_file
    import copy

    model64 = copy.deepcopy(model).double()
    results = {}
    for name, x, calib, left in inputs:
        with torch.no_grad():
            out = model(x, calib, left)
            tensors = {
                "images": x.contiguous(),
                "lane_logits": out["pred_logits"].contiguous(),
                "lane_control": out["pred_boxes"].contiguous(),
                "lane_endpoints": out["pred_endpoints"].contiguous(),
                "assoc_features": out["assoc_features"].contiguous(),
                "object_logits": out["obj_logits"].contiguous(),
                "object_boxes": out["obj_boxes"].contiguous(),
            }
            tensors["assoc_all"] = all_pairs(model, out["assoc_features"][0], torch)
            raw = out
            out = model.thresh_and_assoc_estimates(out, thresh=LANE_THRESH)
            sizes = torch.tensor([[800.0, 448.0]])
            base, objects = postprocessors["bbox"](out, sizes, objects=True)
            lanes = vis_tools.get_selected_estimates(base, thresh=LANE_THRESH)[0]
            objs = vis_tools.get_selected_objects(objects, thresh=OBJECT_THRESH)
            # The refinement net as validator_tr.py runs it: only when an object is kept.
            if objs["anything_to_feed"]:
                _, refined = model.refine_obj_seg(raw, objs, calib)
                tensors["refine_boxes"] = objs["small_rendered_polygons"].float().contiguous()
                tensors["refine_probs"] = refined.contiguous()
        save_file(tensors, os.path.join(a.out, f"{name}.safetensors"))
        # The same forward pass in float64: how far float32 rounding alone moves the
        # outputs (the reference's own float32 outputs against these).
        with torch.no_grad():
            o64 = model64(x.double(), calib.double(), left)
        exact = {k: o64[v].float().contiguous() for k, v in OUTPUT_KEYS.items()}
        with torch.no_grad():
            exact["assoc_all"] = all_pairs(model64, o64["assoc_features"][0], torch).float()
            if objs["anything_to_feed"]:
                # Its refine_obj_seg casts with `.float()`: the identity for this call, so
                # that the float64 network refines the same boxes in float64.
                to_float = torch.Tensor.float
                torch.Tensor.float = lambda self, *args, **kwargs: self
                try:
                    _, refined64 = model64.refine_obj_seg(o64, objs, calib.double())
                finally:
                    torch.Tensor.float = to_float
                exact["refine_probs"] = refined64.float().contiguous()
        save_file(exact, os.path.join(a.out, f"{name}.f64.safetensors"))
        prob = base[0]["probs"][:, 1].numpy()
        kept = [int(i) for i in np.nonzero(prob > LANE_THRESH)[0]]
        oprob = objects["probs"].numpy()
        okept = [int(i) for i in np.nonzero(oprob[:, :-1].max(-1) >= OBJECT_THRESH)[0]]
        results[name] = {
            "left_hand_traffic": left,
            "lanes": {
                "queries": kept,
                "scores": [float(s) for s in lanes.get("scores", [])],
                "control_points": np.asarray(lanes.get("boxes", np.zeros((0, 3, 2)))).tolist(),
                "assoc": np.asarray(lanes.get("assoc", np.zeros((0, 0)))).tolist(),
                "merged_control_points": np.asarray(lanes.get("merged_coeffs", np.zeros((0, 3, 2)))).tolist(),
            },
            "objects": {
                "queries": okept,
                "classes": [int(c) for c in objs["probs"][:, :-1].argmax(-1)] if len(okept) else [],
                "probs": np.asarray(objs["probs"]).tolist(),
                "corners": np.asarray(objs["corners"]).tolist(),
            },
        }
        print(f"{name}: {len(kept)} lanes, {len(okept)} objects kept", file=sys.stderr)
    with open(os.path.join(a.out, "reference.json"), "w") as f:
        json.dump(results, f, indent=1)
    write_fixture(model, inputs, results, a.out, torch)
    if a.bench_runs > 0:
        bench(model, inputs[0], a.bench_runs, a.out, torch)


def bench(model, first, runs, out, torch):
    """The reference forward pass (eval, no_grad) at batch 1 on TORCH_THREADS threads: the
    median of `runs` after one warm-up. Its forward cannot take a larger batch (it
    concatenates a batch-1 BEV encoding with the batch's image encoding)."""
    import time

    _, x, calib, left = first
    times = []
    with torch.no_grad():
        model(x, calib, left)
        for _ in range(runs):
            t0 = time.perf_counter()
            model(x, calib, left)
            times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    result = {
        "engine": "the STSU reference code (PyTorch, fp32)",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "input": [448, 800],
        "runs": runs,
        "batch1_ms_median": times[len(times) // 2],
        "batch1_ms_all": times,
    }
    with open(os.path.join(out, "bench.json"), "w") as f:
        json.dump(result, f, indent=1)
    print(f"reference forward, batch 1: {result['batch1_ms_median']:.0f} ms (median of {runs})", file=sys.stderr)


def all_pairs(model, f, torch):
    """The association classifier on every ordered pair of queries (the reference
    evaluates it on the kept lanes only: that block is part of this)."""
    n = f.shape[0]
    pairs = torch.cat([f.unsqueeze(1).expand(n, n, -1), f.unsqueeze(0).expand(n, n, -1)], -1)
    return model.association_classifier(pairs).sigmoid().squeeze(-1).contiguous()


FIXTURE_CHANNELS = [0, 1]
FIXTURE_CAMERAS = 2
# The reference's output tensors by the names the parity test reads.
OUTPUT_KEYS = {
    "lane_logits": "pred_logits",
    "lane_control": "pred_boxes",
    "lane_endpoints": "pred_endpoints",
    "assoc_features": "assoc_features",
    "object_logits": "obj_logits",
    "object_boxes": "obj_boxes",
}


def write_fixture(model, inputs, results, out, torch):
    """fixture.json, small enough to commit (testdata/stsu-reference/): the reference's
    BEV positional encoding of the first FIXTURE_CAMERAS cameras (channels FIXTURE_CHANNELS
    of its depth and of its lateral half: sin and cos of the coordinate itself, 8
    significant digits) and the raw boxes and post-processed corners of a few kept
    objects."""
    pe = model.backbone[1]
    fixture = {"channels": FIXTURE_CHANNELS, "bev": [], "boxes": []}
    seen = set()
    for name, _, calib, _ in inputs:
        key = tuple(calib.flatten().tolist())
        if key in seen or len(seen) == FIXTURE_CAMERAS:
            continue
        seen.add(key)
        small = calib.clone()
        small[:2, :] = small[:2, :] / 16
        with torch.no_grad():
            bev = pe(torch.zeros(1, 256, 28, 50), small, bev=True, abs_bev=True)[0]
        depth = bev[:64][FIXTURE_CHANNELS]
        lateral = bev[64:][FIXTURE_CHANNELS]
        fixture["bev"].append({
            "input": name,
            "intrinsics_800x448": [float(calib[0, 0]), float(calib[1, 1]), float(calib[0, 2]), float(calib[1, 2])],
            "depth": [float(f"{v:.8g}") for v in depth.flatten().tolist()],
            "lateral": [float(f"{v:.8g}") for v in lateral.flatten().tolist()],
        })
    from safetensors.torch import load_file

    for name, r in results.items():
        boxes = load_file(os.path.join(out, f"{name}.safetensors"))["object_boxes"][0]
        for q, corners in list(zip(r["objects"]["queries"], r["objects"]["corners"]))[:4]:
            fixture["boxes"].append({"input": name, "query": q, "raw": boxes[q].tolist(), "corners": corners})
    with open(os.path.join(out, "fixture.json"), "w") as f:
        json.dump(fixture, f)


def calibrate(model, inputs, F):
    """Shifts the last biases of the lane, object and association heads so that on every
    input about LANES_KEPT lanes, OBJECTS_KEPT objects and some successor pairs pass the
    post-processing thresholds, and no score lies within MARGIN of a threshold (so that
    rounding differences between implementations cannot change what is kept). A bias
    shift moves the logits it feeds by the same amount, so one forward pass per input
    serves the whole search."""
    import torch

    outs = [model(x, calib, left) for _, x, calib, left in inputs]
    lane_logits = [o["pred_logits"][0] for o in outs]
    obj_logits = [o["obj_logits"][0] for o in outs]

    # Lanes: softmax[1] of 3 logits; raising bias[1] raises every lane score.
    def lane_scores(s):
        res = []
        for l in lane_logits:
            l = l.clone()
            l[:, 1] += s
            res.append(F.softmax(l, -1)[:, 1])
        return res

    shift = search(lane_scores, LANE_THRESH, LANES_KEPT)
    model.class_embed.layers[-1].bias[1] += shift
    kept = [t > LANE_THRESH for t in lane_scores(shift)]

    # Objects: the largest of the 8 class probabilities. Raising every class bias but the
    # no-object one raises it, but 8 nearly equal classes share the mass, so the classes
    # are also staggered (class k by -k / 2): one of them can dominate.
    stagger = -0.5 * torch.arange(8, dtype=torch.float32)

    def object_scores(s):
        res = []
        for l in obj_logits:
            l = l.clone()
            l[:, :-1] += s + stagger
            res.append(F.softmax(l, -1)[:, :-1].max(-1)[0])
        return res

    shift = search(object_scores, OBJECT_THRESH, OBJECTS_KEPT)
    model.object8_class_net.layers[-1].bias[:-1] += shift + stagger

    # Association among the kept lanes (the classifier's last layer is linear, so its
    # bias shifts the logit): a few pairs above 0.5, none near 0.4 or 0.5.
    pre = []
    for o, k in zip(outs, kept):
        f = o["assoc_features"][0][k]
        n = f.shape[0]
        pairs = torch.cat([f.unsqueeze(1).expand(n, n, -1), f.unsqueeze(0).expand(n, n, -1)], -1)
        pre.append(model.association_classifier(pairs).squeeze(-1).flatten())

    def assoc_scores(s):
        return [(p + s).sigmoid() for p in pre]

    shift = search(assoc_scores, ASSOC_MERGE, max(3, LANES_KEPT // 3), others=[ASSOC_THRESH],
                   per_input=False)
    model.association_classifier.layers[-1].bias[0] += shift


def search(scores_of, thresh, keep, others=(), per_input=True):
    """A bias shift s with about `keep` scores above `thresh` per input on average, at
    least 2 and at most 60 % on every input (`per_input`; else 2 in all), and no score
    within MARGIN of `thresh` or of `others`. Scores rise with s."""
    import torch

    lo, hi = -1000.0, 1000.0
    for _ in range(60):
        mid = (lo + hi) / 2
        counts = [int((t > thresh).sum()) for t in scores_of(mid)]
        if sum(counts) < keep * len(counts):
            lo = mid
        else:
            hi = mid
    base = hi
    for step in [0.0] + [d * sgn for d in np.linspace(0.002, 3.0, 1500) for sgn in (1, -1)]:
        s = base + step
        ts = scores_of(s)
        ok = all(
            bool(((t - th).abs() > MARGIN).all()) for t in ts for th in (thresh, *others)
        ) and (
            all(2 <= int((t > thresh).sum()) <= 0.6 * t.numel() for t in ts)
            if per_input
            else sum(int((t > thresh).sum()) for t in ts) >= 2
        )
        if ok:
            return s
    spread = [(float(t.min()), float(t.max())) for t in scores_of(base)]
    raise SystemExit(f"no bias keeps every score {MARGIN} from {thresh} (scores at the best shift: {spread})")


if __name__ == "__main__":
    main()
