#!/usr/bin/env python3
# SPDX-License-Identifier: MIT OR Apache-2.0
"""A PyTorch reference of bevgraph's STSU network (crates/model), layer for layer.

It builds the network from the `config.json` that bevgraph writes (a burn `StsuConfig`),
loads the weights that bevgraph exports (`model::torch_reference::torch_weights`, safetensors in
PyTorch's layout), and runs the same forward pass: normalisation, backbone (ResNet or
MobileNetV2, dilated to output stride 16 or 8), ASPP head, 1x1 input projection,
positional encoding (image sine / flat-world BEV with the log option / split),
post-norm DETR transformer with the encodings added to queries and keys in every layer,
lane heads (detection, control points, association features, pairwise classifier) and
object heads (class, box) on every decoder layer. The module attribute names are the burn
parameter paths, so `load_state_dict(strict)` proves that every weight has its place.

Commands (run `bench/setup.sh` first for a Python with torch, numpy and safetensors):

  check DIR [--tol 1e-4]     DIR has config.json, weights.safetensors and io.safetensors
                             (the input batch and bevgraph's outputs for it, written by
                             `bevgraph bench model --export DIR`); runs the same input and
                             compares every output (all decoder layers); exit 1 when any
                             differs by more than --tol
  bench DIR --threads N      times the forward pass on io.safetensors's input: --warmup
        [--runs R] [--warmup W] [--channels-last] [--json FILE]
                             untimed runs, then the median of --runs; torch.set_num_threads(N)
  train-bench DIR --threads N
        [--warmup W] [--channels-last] [--json FILE]
                             DIR from `bevgraph bench train --export DIR`: config.json and
                             weights.safetensors (the initial weights), train.json (the
                             resolved training config), targets.json (per step: the input file,
                             the GT targets and the learning rates); runs crates/train's step
                             (matching with scipy, the set criterion, backward, clipping, AdamW)
                             on each batch and reports the median step time after W steps
  flops DIR [--json FILE]    counts the floating-point operations of the forward pass on
                             io.safetensors's input, and of forward + backward
                             (torch.utils.flop_counter: matrix products and convolutions,
                             2 per multiply-add)
  torchvision-resnet OUT     writes OUT/resnet.pth, a torchvision-layout ResNet state dict
        [--block basic|bottleneck] [--layers 1,1,1,1] [--width 8] [--seed 0]
                             (conv1, bn1, layer1.0.conv1, ..., downsample.0/1, fc), and
                             OUT/resnet_io.safetensors: an input `x` and the network's
                             stride-4 (`low_level`, after layer1) and last (`out`) maps

Nothing here is copied from another project: it is written from crates/model's docs.
"""

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

# ---------------------------------------------------------------- building blocks


class ConvBnAct(nn.Module):
    """Bias-free k x k conv (padding dilation*(k-1)/2), batch norm, activation."""

    def __init__(self, cin, cout, k, stride=1, dilation=1, groups=1, act="Relu"):
        super().__init__()
        pad = dilation * (k - 1) // 2
        self.conv = nn.Conv2d(cin, cout, k, stride, pad, dilation, groups, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.act = act

    def forward(self, x):
        y = self.bn(self.conv(x))
        if self.act == "Relu":
            return F.relu(y)
        if self.act == "Relu6":
            return F.relu6(y)
        return y


def conv(cin, cout, k, stride=1, dilation=1):
    """A bias-free k x k convolution with padding dilation*(k-1)/2."""
    return nn.Conv2d(cin, cout, k, stride, dilation * (k - 1) // 2, dilation, bias=False)


class Downsample(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv = conv(cin, cout, 1, stride)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return self.bn(self.conv(x))


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin, planes, stride, dilation):
        super().__init__()
        self.conv1 = conv(cin, planes, 3, stride, dilation)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv(planes, planes, 3, 1, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = (
            Downsample(cin, planes, stride) if stride != 1 or cin != planes else None
        )

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin, planes, stride, dilation):
        super().__init__()
        out = planes * 4
        self.conv1 = conv(cin, planes, 1)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv(planes, planes, 3, stride, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv(planes, out, 1)
        self.bn3 = nn.BatchNorm2d(out)
        self.downsample = Downsample(cin, out, stride) if stride != 1 or cin != out else None

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return F.relu(y + identity)


class ResNet(nn.Module):
    """Dilated ResNet feature extractor (bevgraph's `ResNetConfig`)."""

    def __init__(self, cfg):
        super().__init__()
        block = BasicBlock if cfg["block"] == "Basic" else Bottleneck
        width, os = cfg["width"], cfg["output_stride"]
        self.conv1 = conv(3, width, 7, 2)
        self.bn1 = nn.BatchNorm2d(width)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        dilate = [False, False, os == 8, True]
        cin, dilation = width, 1
        for i, n in enumerate(cfg["layers"]):
            planes = width << i
            stride = 1 if i == 0 else 2
            previous = dilation
            if dilate[i]:
                dilation *= stride
                stride = 1
            blocks = []
            for b in range(n):
                s, d = (stride, previous) if b == 0 else (1, dilation)
                blocks.append(block(cin, planes, s, d))
                cin = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.ModuleList(blocks))

    def forward(self, x):
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        for b in self.layer1:
            x = b(x)
        low = x
        for stage in (self.layer2, self.layer3, self.layer4):
            for b in stage:
                x = b(x)
        return low, x


def make_divisible(v):
    """torchvision's _make_divisible(v, 8)."""
    new_v = max(8, int(v + 4) // 8 * 8)
    if new_v < 0.9 * v:
        new_v += 8
    return new_v


class InvertedResidual(nn.Module):
    def __init__(self, cin, cout, stride, t, dilation):
        super().__init__()
        hidden = cin * t
        self.expand = ConvBnAct(cin, hidden, 1, act="Relu6") if t != 1 else None
        self.dw = ConvBnAct(hidden, hidden, 3, stride, dilation, hidden, "Relu6")
        self.project = conv(hidden, cout, 1)
        self.bn = nn.BatchNorm2d(cout)
        self.use_residual = stride == 1 and cin == cout

    def forward(self, x):
        h = x if self.expand is None else self.expand(x)
        y = self.bn(self.project(self.dw(h)))
        return x + y if self.use_residual else y


MOBILENET_SETTINGS = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
]


class MobileNetV2(nn.Module):
    """Dilated MobileNetV2 features.0..17 (bevgraph's `MobileNetV2Config`)."""

    LOW_LEVEL_INDEX = 3

    def __init__(self, cfg):
        super().__init__()
        wm, os = cfg["width_mult"], cfg["output_stride"]
        stem = make_divisible(32 * wm)
        layers = [ConvBnAct(3, stem, 3, 2, act="Relu6")]
        current, rate, cin = 2, 1, stem
        for t, c, n, s in MOBILENET_SETTINGS:
            out = make_divisible(c * wm)
            for i in range(n):
                stride = s if i == 0 else 1
                if current == os:
                    block_stride, block_rate = 1, rate
                    rate *= stride
                else:
                    current *= stride
                    block_stride, block_rate = stride, 1
                layers.append(InvertedResidual(cin, out, block_stride, t, block_rate))
                cin = out
        self.features = nn.ModuleList(layers)

    def forward(self, x):
        low = None
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i == self.LOW_LEVEL_INDEX:
                low = x
        return low, x


def backbone_out_channels(cfg):
    (kind, c), = cfg.items()
    if kind == "ResNet":
        return c["width"] * 8 * (1 if c["block"] == "Basic" else 4)
    return make_divisible(320 * c["width_mult"])


class Aspp(nn.Module):
    def __init__(self, cin, os, cfg):
        super().__init__()
        c, scale = cfg["channels"], 2 if os == 8 else 1
        self.conv1x1 = ConvBnAct(cin, c, 1)
        self.atrous = nn.ModuleList(
            ConvBnAct(cin, c, 3, dilation=r * scale) for r in cfg["rates"]
        )
        self.pooling = ConvBnAct(cin, c, 1)
        self.project = ConvBnAct(5 * c, c, 1)

    def forward(self, x):
        b, _, h, w = x.shape
        pooled = self.pooling(x.mean(dim=(2, 3), keepdim=True))
        branches = [self.conv1x1(x)] + [a(x) for a in self.atrous]
        branches.append(pooled.expand(b, pooled.shape[1], h, w))
        return self.project(torch.cat(branches, 1))  # dropout: inference


class DeepLabHead(nn.Module):
    def __init__(self, cin, os, cfg):
        super().__init__()
        self.aspp = Aspp(cin, os, cfg["aspp"])
        self.output_stride = os

    def forward(self, x):
        y = self.aspp(x)
        if self.output_stride == 8:
            h, w = y.shape[2:]
            y = F.interpolate(
                y, size=(max(h // 2, 1), max(w // 2, 1)), mode="bilinear", align_corners=False
            )
        return y


# ---------------------------------------------------------------- positional encodings


def sine_encode(t, num_feats, temperature):
    """t [B, H, W] (radians) -> [B, F, H, W]: sin at even, cos at odd channels."""
    inv = torch.tensor(
        [1.0 / temperature ** ((2 * (i // 2)) / num_feats) for i in range(num_feats)],
        dtype=torch.float64,
    ).to(torch.float32)
    arg = t.unsqueeze(1) * inv.view(1, -1, 1, 1)
    odd = (torch.arange(num_feats) % 2 == 1).view(1, -1, 1, 1)
    return torch.where(odd, arg.cos(), arg.sin())


class PositionEncoding(nn.Module):
    """Image (DETR), BEV (flat world, optional log depth) or split, as crates/model/src/position."""

    ABOVE_HORIZON = -1.0

    def __init__(self, cfg, d_model):
        super().__init__()
        kind = cfg["kind"]
        self.image_channels = {"Image": d_model, "Bev": 0, "Split": d_model // 2}[kind]
        self.bev_channels = d_model - self.image_channels
        self.log = cfg["log"]
        self.temperature = cfg["temperature"]
        self.x_limit = cfg["x_limit"]
        self.z_limit = cfg["z_limit"]

    def forward(self, feat_size, image_size, intrinsics, camera_height):
        b = intrinsics.shape[0]
        parts = []
        if self.image_channels:
            parts.append(self.image(feat_size, b))
        if self.bev_channels:
            parts.append(self.bev(feat_size, image_size, intrinsics, camera_height))
        return torch.cat(parts, 1)

    def image(self, size, batch):
        h, w = size
        f = self.image_channels // 2
        rows = torch.arange(1, h + 1, dtype=torch.float32) * (2 * math.pi / (h + 1e-6))
        cols = torch.arange(1, w + 1, dtype=torch.float32) * (2 * math.pi / (w + 1e-6))
        rows = rows.view(1, h, 1).expand(1, h, w)
        cols = cols.view(1, 1, w).expand(1, h, w)
        pos = torch.cat(
            [sine_encode(rows, f, self.temperature), sine_encode(cols, f, self.temperature)], 1
        )
        return pos.expand(batch, 2 * f, h, w)

    def bev(self, size, image_size, intrinsics, camera_height):
        h, w = size
        img_h, img_w = image_size
        f = self.bev_channels // 2
        b = intrinsics.shape[0]
        sx, sy = w / img_w, h / img_h
        fx, fy, cx, cy = (intrinsics[:, i].reshape(b, 1, 1) for i in range(4))
        fx, fy, cx, cy = fx * sx, fy * sy, cx * sx, cy * sy
        rows = torch.arange(0, h, dtype=torch.float32).view(1, h, 1)
        cols = torch.arange(0, w, dtype=torch.float32).view(1, 1, w)
        down = (rows - cy) / fy
        across = (cols - cx) / fx
        below = down > 0.0
        safe = down.masked_fill(~below, 1.0)
        z = (camera_height.reshape(b, 1, 1) / safe).clamp(max=self.z_limit)
        x = (across * z).clamp(-self.x_limit, self.x_limit)
        if self.log:
            t_z = z.log1p() / math.log(1.0 + self.z_limit)
        else:
            t_z = z / self.z_limit
        t_x = (x + self.x_limit) / (2.0 * self.x_limit)
        above = (~below).expand(b, h, w)
        t_z = t_z.expand(b, h, w).masked_fill(above, self.ABOVE_HORIZON)
        t_x = t_x.masked_fill(above, self.ABOVE_HORIZON)
        return torch.cat(
            [
                sine_encode(t_z * (2 * math.pi), f, self.temperature),
                sine_encode(t_x * (2 * math.pi), f, self.temperature),
            ],
            1,
        )


# ---------------------------------------------------------------- transformer


class MultiHeadAttention(nn.Module):
    """burn's MultiHeadAttention: query/key/value/output linears, softmax(q k^T / sqrt(d_k))."""

    def __init__(self, d_model, n_heads):
        super().__init__()
        self.query = nn.Linear(d_model, d_model)
        self.key = nn.Linear(d_model, d_model)
        self.value = nn.Linear(d_model, d_model)
        self.output = nn.Linear(d_model, d_model)
        self.n_heads = n_heads

    def forward(self, q, k, v):
        b, lq, d = q.shape
        lk = k.shape[1]
        h = self.n_heads

        def heads(x, n):
            return x.view(b, n, h, d // h).transpose(1, 2)

        ctx = F.scaled_dot_product_attention(
            heads(self.query(q), lq), heads(self.key(k), lk), heads(self.value(v), lk)
        )
        return self.output(ctx.transpose(1, 2).reshape(b, lq, d))


class EncoderLayer(nn.Module):
    def __init__(self, d, heads, ff):
        super().__init__()
        self.self_attn = MultiHeadAttention(d, heads)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)

    def forward(self, src, pos):
        qk = src + pos
        src = self.norm1(src + self.self_attn(qk, qk, src))
        return self.norm2(src + self.linear2(F.relu(self.linear1(src))))


class DecoderLayer(nn.Module):
    def __init__(self, d, heads, ff):
        super().__init__()
        self.self_attn = MultiHeadAttention(d, heads)
        self.multihead_attn = MultiHeadAttention(d, heads)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)

    def forward(self, tgt, query_pos, memory, pos):
        q = tgt + query_pos
        tgt = self.norm1(tgt + self.self_attn(q, q, tgt))
        tgt = self.norm2(tgt + self.multihead_attn(tgt + query_pos, memory + pos, memory))
        return self.norm3(tgt + self.linear2(F.relu(self.linear1(tgt))))


class Stack(nn.Module):
    """`layers` (+ the decoder's shared final `norm`)."""

    def __init__(self, layers, norm=None):
        super().__init__()
        self.layers = nn.ModuleList(layers)
        if norm is not None:
            self.norm = norm


class Transformer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d, h, ff = cfg["d_model"], cfg["n_heads"], cfg["d_ff"]
        self.encoder = Stack([EncoderLayer(d, h, ff) for _ in range(cfg["num_encoder_layers"])])
        self.decoder = Stack(
            [DecoderLayer(d, h, ff) for _ in range(cfg["num_decoder_layers"])], nn.LayerNorm(d)
        )
        # The decoder starts from the query embeddings instead of zeros (absent = off).
        self.query_as_target = bool(cfg.get("query_as_target", False))

    def forward(self, src, pos, query_pos):
        memory = src
        for layer in self.encoder.layers:
            memory = layer(memory, pos)
        out = query_pos.clone() if self.query_as_target else torch.zeros_like(query_pos)
        hs = []
        for layer in self.decoder.layers:
            out = layer(out, query_pos, memory, pos)
            hs.append(self.decoder.norm(out))
        return hs


# ---------------------------------------------------------------- heads


class Mlp(nn.Module):
    def __init__(self, cin, hidden, cout, n):
        super().__init__()
        dims = [cin] + [hidden] * (n - 1) + [cout]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, x, start=0):
        last = len(self.layers) - 1
        for i in range(start, len(self.layers)):
            x = self.layers[i](x)
            if i < last:
                x = F.relu(x)
        return x


class LaneHead(nn.Module):
    def __init__(self, cfg, d):
        super().__init__()
        r = cfg["num_control_points"]
        self.class_embed = Mlp(d, cfg["hidden"], 2, cfg["num_layers"])
        self.control_embed = Mlp(d, cfg["hidden"], 2 * r, cfg["num_layers"])
        self.assoc_embed = Mlp(d, cfg["assoc_hidden"], cfg["assoc_dim"], cfg["assoc_layers"])
        self.assoc_classifier = Mlp(
            2 * cfg["assoc_dim"], cfg["classifier_hidden"], 1, cfg["classifier_layers"]
        )
        self.r = r

    def forward(self, hs):
        b, n, _ = hs.shape
        feats = self.assoc_embed(hs)
        return {
            "logits": self.class_embed(hs),
            "control": torch.sigmoid(self.control_embed(hs)).reshape(b, n, self.r, 2),
            "assoc_features": feats,
            "assoc_logits": self.associate(feats),
        }

    def associate(self, f):
        """classifier(concat(F_i, F_j)) for every ordered pair, the first linear split in two."""
        b, n, delta = f.shape
        first = self.assoc_classifier.layers[0]
        w = first.weight  # [hidden, 2 delta]
        pre = (f @ w[:, :delta].T).unsqueeze(2) + (f @ w[:, delta:].T).unsqueeze(1)
        pre = pre + first.bias
        if len(self.assoc_classifier.layers) > 1:
            pre = self.assoc_classifier(F.relu(pre), start=1)
        return pre.reshape(b, n, n)


class ObjectHead(nn.Module):
    def __init__(self, cfg, num_classes, d):
        super().__init__()
        self.class_embed = Mlp(d, cfg["hidden"], num_classes + 1, cfg["num_layers"])
        self.bbox_embed = Mlp(d, cfg["hidden"], 4, cfg["num_layers"])
        self.angle_embed = Mlp(d, cfg["hidden"], 1, cfg["num_layers"])

    def forward(self, hs):
        bbox = torch.sigmoid(self.bbox_embed(hs))
        angle = torch.sigmoid(self.angle_embed(hs)) * math.pi
        return {"logits": self.class_embed(hs), "boxes": torch.cat([bbox, angle], 2)}


# ---------------------------------------------------------------- the network


class Stsu(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        (kind, bcfg), = cfg["backbone"].items()
        self.backbone = ResNet(bcfg) if kind == "ResNet" else MobileNetV2(bcfg)
        os = bcfg["output_stride"]
        cin = backbone_out_channels(cfg["backbone"])
        self.head = DeepLabHead(cin, os, cfg["head"])
        t = cfg["transformer"]
        d = t["d_model"]
        self.input_proj = nn.Conv2d(cfg["head"]["aspp"]["channels"], d, 1)
        self.position = PositionEncoding(cfg["position"], d)
        self.transformer = Transformer(t)
        self.query_embed = nn.Embedding(cfg["num_lane_queries"], d)
        self.left_query_embed = nn.Embedding(cfg["num_lane_queries"], d)
        self.object_embed = nn.Embedding(cfg["num_object_queries"], d)
        self.left_object_embed = nn.Embedding(cfg["num_object_queries"], d)
        self.lane_head = LaneHead(cfg["lane_head"], d)
        self.object_head = ObjectHead(cfg["object_head"], len(cfg["classes"]), d)
        self.register_buffer(
            "pixel_mean", torch.tensor(cfg["pixel_mean"]).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer(
            "pixel_std", torch.tensor(cfg["pixel_std"]).view(1, 3, 1, 1), persistent=False
        )
        self.n_lanes = cfg["num_lane_queries"]

    def forward(self, images, intrinsics, camera_height, left_hand_traffic):
        b, _, h, w = images.shape
        x = (images - self.pixel_mean) / self.pixel_std
        _, feat = self.backbone(x)
        src = self.input_proj(self.head(feat))
        _, d, hf, wf = src.shape
        pos = self.position((hf, wf), (h, w), intrinsics, camera_height)
        right = torch.cat([self.query_embed.weight, self.object_embed.weight], 0)
        left = torch.cat([self.left_query_embed.weight, self.left_object_embed.weight], 0)
        query_pos = torch.where(left_hand_traffic.bool().view(b, 1, 1), left, right)
        tokens = lambda t: t.reshape(b, d, hf * wf).transpose(1, 2)  # noqa: E731
        hs = self.transformer(tokens(src), tokens(pos), query_pos)
        outs = [
            {"lanes": self.lane_head(x[:, : self.n_lanes]), "objects": self.object_head(x[:, self.n_lanes :])}
            for x in hs
        ]
        return outs  # first decoder layer first; the last is the model's output


def load_model(directory):
    """The network of DIR/config.json with the weights of DIR/weights.safetensors."""
    directory = Path(directory)
    cfg = json.loads((directory / "config.json").read_text())
    net = Stsu(cfg)
    weights = load_file(directory / "weights.safetensors")
    state = net.state_dict()
    # Batch norms' num_batches_tracked counts training steps: not part of inference.
    missing = sorted(k for k in state if k not in weights and not k.endswith("num_batches_tracked"))
    unused = sorted(k for k in weights if k not in state)
    bad = [
        f"{k}: ours {list(state[k].shape)}, file {list(v.shape)}"
        for k, v in weights.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unused or bad:
        raise SystemExit(
            f"{directory / 'weights.safetensors'} does not fit the reference network:\n"
            + "\n".join(
                [f"  missing from the file: {k}" for k in missing]
                + [f"  not in the reference: {k}" for k in unused]
                + [f"  shape mismatch {k}" for k in bad]
            )
        )
    net.load_state_dict(weights, strict=False)
    return net.eval(), cfg


def inputs_of(io):
    return io["images"], io["intrinsics"], io["camera_height"], io["left_hand_traffic"]


def named_outputs(outs):
    """name -> tensor, with the names of model::torch_reference::ParityTensors."""
    named = {}
    for i, o in enumerate(outs):
        prefix = "" if i == len(outs) - 1 else f"aux.{i}."
        for branch, tensors in o.items():
            for k, v in tensors.items():
                named[f"{prefix}{branch}.{k}"] = v
    return named


# ---------------------------------------------------------------- commands


def cmd_check(a):
    net, _ = load_model(a.dir)
    io = load_file(Path(a.dir) / "io.safetensors")
    with torch.inference_mode():
        ours = named_outputs(net(*inputs_of(io)))
    expected = {k: v for k, v in io.items() if k.startswith(("lanes.", "objects.", "aux."))}
    failed = False
    if set(ours) != set(expected):
        print(f"output names differ: reference {sorted(ours)}, bevgraph {sorted(expected)}")
        failed = True
    worst = 0.0
    for name in sorted(expected):
        if name not in ours:
            continue
        a_, b_ = ours[name], expected[name]
        if a_.shape != b_.shape:
            print(f"{name}: shape reference {list(a_.shape)}, bevgraph {list(b_.shape)}")
            failed = True
            continue
        diff = (a_ - b_).abs().max().item()
        worst = max(worst, diff)
        ok = diff <= a.tol
        failed |= not ok
        print(f"{name:28s} {str(list(a_.shape)):18s} max |diff| {diff:.3e}{'' if ok else '  > tol'}")
    verdict = "FAIL" if failed else "ok"
    print(f"parity {verdict}: {len(expected)} outputs, largest difference {worst:.3e} (tol {a.tol:g})")
    return 1 if failed else 0


def cmd_bench(a):
    torch.set_num_threads(a.threads)
    net, cfg = load_model(a.dir)
    io = load_file(Path(a.dir) / "io.safetensors")
    args = inputs_of(io)
    if a.channels_last:
        net = net.to(memory_format=torch.channels_last)
        args = (args[0].contiguous(memory_format=torch.channels_last),) + args[1:]
    times = []
    with torch.inference_mode():
        for i in range(a.warmup + a.runs):
            t = time.perf_counter()
            net(*args)
            ms = (time.perf_counter() - t) * 1e3
            if i >= a.warmup:
                times.append(ms)
    med = statistics.median(times)
    result = {
        "engine": "pytorch" + ("-channels-last" if a.channels_last else ""),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "input": list(args[0].shape),
        "runs": a.runs,
        "warmup": a.warmup,
        "median_ms": med,
        "min_ms": min(times),
        "times_ms": times,
    }
    print(
        f"pytorch {torch.__version__}: input {list(args[0].shape)}, {result['threads']} threads, "
        f"median {med:.1f} ms over {a.runs} runs (min {min(times):.1f} ms)"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1))
    return 0


def cmd_flops(a):
    from torch.utils.flop_counter import FlopCounterMode

    net, _ = load_model(a.dir)
    io = load_file(Path(a.dir) / "io.safetensors")
    args = inputs_of(io)
    with torch.inference_mode(), FlopCounterMode(display=False) as fwd:
        net(*args)
    # Backward in eval mode: a training-mode batch norm refuses a batch of one (the ASPP
    # pooling branch), and the counter counts matrix products and convolutions only, which
    # the mode does not change.
    with FlopCounterMode(display=False) as both:
        outs = net(*args)
        loss = sum(v.float().sum() for o in outs for t in o.values() for v in t.values() if v is not None)
        loss.backward()
    result = {
        "torch": torch.__version__,
        "input": list(args[0].shape),
        "forward_flops": fwd.get_total_flops(),
        "forward_backward_flops": both.get_total_flops(),
    }
    print(
        f"input {result['input']}: forward {result['forward_flops'] / 1e9:.1f} GFLOP, "
        f"forward + backward {result['forward_backward_flops'] / 1e9:.1f} GFLOP"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1))
    return 0


class TorchvisionBasic(nn.Module):
    """torchvision's BasicBlock key layout: conv1, bn1, conv2, bn2, downsample.{0,1}."""

    def __init__(self, cin, planes, stride, dilation, expansion=1):
        super().__init__()
        self.conv1 = conv(cin, planes, 3, stride, dilation)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv(planes, planes, 3, 1, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or cin != planes:
            self.downsample = nn.Sequential(conv(cin, planes, 1, stride), nn.BatchNorm2d(planes))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x))))) + identity)


class TorchvisionBottleneck(nn.Module):
    """torchvision's Bottleneck key layout (stride on the 3x3, "v1.5")."""

    def __init__(self, cin, planes, stride, dilation):
        super().__init__()
        out = planes * 4
        self.conv1 = conv(cin, planes, 1)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv(planes, planes, 3, stride, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv(planes, out, 1)
        self.bn3 = nn.BatchNorm2d(out)
        self.downsample = None
        if stride != 1 or cin != out:
            self.downsample = nn.Sequential(conv(cin, out, 1, stride), nn.BatchNorm2d(out))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        return F.relu(self.bn3(self.conv3(y)) + identity)


class TorchvisionResNet(nn.Module):
    """A ResNet with torchvision's state-dict keys (conv1, bn1, layerN.i.*, fc), dilated at
    output stride 16 as torchvision's replace_stride_with_dilation=[False, False, True]."""

    def __init__(self, block, layers, width, num_classes=10):
        super().__init__()
        cls, e = (TorchvisionBasic, 1) if block == "basic" else (TorchvisionBottleneck, 4)
        self.conv1 = conv(3, width, 7, 2)
        self.bn1 = nn.BatchNorm2d(width)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin, dilation = width, 1
        for i, n in enumerate(layers):
            planes, stride, previous = width << i, (1 if i == 0 else 2), dilation
            if i == 3:
                dilation *= stride
                stride = 1
            blocks = []
            for b in range(n):
                s, d = (stride, previous) if b == 0 else (1, dilation)
                blocks.append(cls(cin, planes, s, d))
                cin = planes * e
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.fc = nn.Linear(cin, num_classes)

    def forward(self, x):
        low = self.layer1(self.maxpool(F.relu(self.bn1(self.conv1(x)))))
        return low, self.layer4(self.layer3(self.layer2(low)))


def cmd_torchvision_resnet(a):
    torch.manual_seed(a.seed)
    layers = [int(v) for v in a.layers.split(",")]
    net = TorchvisionResNet(a.block, layers, a.width)
    # Non-trivial batch-norm statistics, so that loading them matters.
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
    net.eval()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), out / "resnet.pth")
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        low, feat = net(x)
    save_file({"x": x, "low_level": low.contiguous(), "out": feat.contiguous()}, out / "resnet_io.safetensors")
    print(f"wrote {out / 'resnet.pth'} ({len(net.state_dict())} tensors) and {out / 'resnet_io.safetensors'}")
    return 0


# ---------------------------------------------------------------- training: the step of crates/train


def angle_distance(a, b):
    """|cos 2a - cos 2b| + |sin 2a - sin 2b| (broadcasting)."""
    return (torch.cos(2 * a) - torch.cos(2 * b)).abs() + (torch.sin(2 * a) - torch.sin(2 * b)).abs()


class SetCriterion:
    """crates/train's HungarianMatcher + SetCriterion (docs/model.md §2), from the resolved
    train.json: lanes matched on class probability and L1 over the control points, objects on
    class, centre, size and angle; cross-entropy with no-object weights, L1 terms over the
    number of GT lanes / objects of the batch, the angle loss, and the association BCE (with
    pos_weight) over every ordered pair of matched estimates; the earlier decoder layers' terms
    added when aux_loss is on."""

    def __init__(self, tcfg, aux):
        self.w = tcfg["loss"]
        self.c = tcfg["matcher"]
        self.aux = aux

    @torch.no_grad()
    def match(self, out, targets):
        from scipy.optimize import linear_sum_assignment

        lanes, objects = out["lanes"], out["objects"]
        b, n, r, _ = lanes["control"].shape
        matches = []
        for s, t in enumerate(targets):
            m = {"lanes": [], "objects": []}
            gt = torch.tensor(t["lane_control"], dtype=torch.float32).reshape(-1, 2 * r)
            if len(gt):
                prob = lanes["logits"][s].softmax(-1)[:, 1:2]
                cost = torch.cdist(lanes["control"][s].reshape(n, 2 * r), gt, p=1) * self.c["cost_control"]
                cost = cost - prob * self.c["cost_class"]
                m["lanes"] = sorted(zip(*linear_sum_assignment(cost.numpy())))
            boxes = torch.tensor(t["object_boxes"], dtype=torch.float32).reshape(-1, 5)
            if len(boxes):
                cls = torch.tensor(t["object_classes"], dtype=torch.long)
                prob = objects["logits"][s].softmax(-1)[:, cls]
                pred = objects["boxes"][s]
                cost = (
                    torch.cdist(pred[:, :2], boxes[:, :2], p=1) * self.c["cost_center"]
                    + torch.cdist(pred[:, 2:4], boxes[:, 2:4], p=1) * self.c["cost_size"]
                    + angle_distance(pred[:, 4:5], boxes[:, 4:5].T) * self.c["cost_angle"]
                    - prob * self.c["cost_object_class"]
                )
                m["objects"] = sorted(zip(*linear_sum_assignment(cost.numpy())))
            matches.append(m)
        return matches

    def layer(self, out, targets):
        w = self.w
        lanes, objects = out["lanes"], out["objects"]
        b, n, r, _ = lanes["control"].shape
        matches = self.match(out, targets)
        zero = lanes["logits"].sum() * 0.0
        # lanes
        y = torch.zeros(b * n, dtype=torch.long)
        rows, gts, assoc_x, assoc_y = [], [], [], []
        for s, m in enumerate(matches):
            for q, t in m["lanes"]:
                y[s * n + q] = 1
                rows.append(s * n + q)
                gts.append(targets[s]["lane_control"][t])
            inc = targets[s]["incidence"]
            for qi, ti in m["lanes"]:
                for qj, tj in m["lanes"]:
                    assoc_x.append((s * n + qi) * n + qj)
                    assoc_y.append(1.0 if inc[ti][tj] else 0.0)
        lane_class = F.cross_entropy(
            lanes["logits"].reshape(b * n, 2), y, weight=torch.tensor([w["lane_no_object"], 1.0])
        )
        if rows:
            num_lanes = max(sum(len(t["lane_control"]) for t in targets), 1)
            pred = lanes["control"].reshape(b * n, 2 * r)[torch.tensor(rows)]
            gt = torch.tensor(gts, dtype=torch.float32).reshape(len(rows), 2 * r)
            lane_control = (pred - gt).abs().sum() / num_lanes
            x = lanes["assoc_logits"].reshape(-1)[torch.tensor(assoc_x)]
            association = F.binary_cross_entropy_with_logits(
                x, torch.tensor(assoc_y), pos_weight=torch.tensor(w["association_pos_weight"])
            )
        else:
            lane_control = association = zero
        # objects
        _, mq, c1 = objects["logits"].shape
        y = torch.full((b * mq,), c1 - 1, dtype=torch.long)
        rows, gts = [], []
        for s, m in enumerate(matches):
            for q, t in m["objects"]:
                y[s * mq + q] = targets[s]["object_classes"][t]
                rows.append(s * mq + q)
                gts.append(targets[s]["object_boxes"][t])
        cw = torch.ones(c1)
        cw[-1] = w["object_no_object"]
        object_class = F.cross_entropy(objects["logits"].reshape(b * mq, c1), y, weight=cw)
        if rows:
            num_objects = max(sum(len(t["object_boxes"]) for t in targets), 1)
            pred = objects["boxes"].reshape(b * mq, 5)[torch.tensor(rows)]
            gt = torch.tensor(gts, dtype=torch.float32)
            center = (pred[:, :2] - gt[:, :2]).abs().sum() / num_objects
            size = (pred[:, 2:4] - gt[:, 2:4]).abs().sum() / num_objects
            angle = angle_distance(pred[:, 4], gt[:, 4]).sum() / num_objects
        else:
            center = size = angle = zero
        terms = {
            "lane_class": lane_class, "lane_control": lane_control, "association": association,
            "object_class": object_class, "object_center": center, "object_size": size, "object_angle": angle,
        }
        weighted = sum(v * w[k] for k, v in terms.items())
        return terms, weighted

    def __call__(self, outs, targets):
        terms, total = self.layer(outs[-1], targets)
        aux_total = total * 0.0
        if self.aux:
            for o in outs[:-1]:
                aux_total = aux_total + self.layer(o, targets)[1]
        terms["aux_total"] = aux_total
        terms["total"] = total + aux_total
        return terms


def freeze_leading(backbone, n):
    """Freezes the backbone's first `n` layers as bevgraph's `Backbone::freeze_leading`:
    no gradients, batch norms on their running statistics."""
    if isinstance(backbone, MobileNetV2):
        layers = list(backbone.features)[:n]
    else:
        stages = [[backbone.conv1, backbone.bn1]] + [
            list(getattr(backbone, f"layer{i}")) for i in range(1, 5)
        ]
        layers = [m for stage in stages[:n] for m in stage]
    for layer in layers:
        layer.eval()  # net.train() is not called again: the flag stays
        for p in layer.parameters():
            p.requires_grad_(False)


def cmd_train_bench(a):
    """Times crates/train's step on the batches `bevgraph bench train` exported."""
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    directory = Path(a.dir)
    net, cfg = load_model(directory)
    net.train()
    tcfg = json.loads((directory / "train.json").read_text())
    freeze_leading(net.backbone, tcfg["optimizer"].get("frozen_backbone_layers", 0))
    steps = json.loads((directory / "targets.json").read_text())
    criterion = SetCriterion(tcfg, cfg.get("aux_loss", False))
    o = tcfg["optimizer"]
    trained = [(k, p) for k, p in net.named_parameters() if p.requires_grad]
    backbone = [p for k, p in trained if k.startswith("backbone.")]
    rest = [p for k, p in trained if not k.startswith("backbone.")]
    optim = torch.optim.AdamW(
        [{"params": rest, "lr": o["lr"]}, {"params": backbone, "lr": o["backbone_lr"]}],
        betas=(o["beta1"], o["beta2"]), eps=o["epsilon"], weight_decay=o["weight_decay"],
    )
    if a.channels_last:
        net = net.to(memory_format=torch.channels_last)
    times, losses = [], []
    for i, st in enumerate(steps):
        io = load_file(directory / st["inputs"])
        args = inputs_of(io)
        if a.channels_last:
            args = (args[0].contiguous(memory_format=torch.channels_last),) + args[1:]
        optim.param_groups[0]["lr"] = st["lr"]
        optim.param_groups[1]["lr"] = st["backbone_lr"]
        t = time.perf_counter()
        terms = criterion(net(*args), st["targets"])
        optim.zero_grad(set_to_none=True)
        terms["total"].backward()
        if o["clip_norm"] > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), o["clip_norm"])
        optim.step()
        loss = {k: v.item() for k, v in terms.items()}
        ms = (time.perf_counter() - t) * 1e3
        losses.append(loss)
        if i >= a.warmup:
            times.append(ms)
    batch = int(args[0].shape[0])
    med = statistics.median(times)
    result = {
        "engine": "pytorch" + ("-channels-last" if a.channels_last else ""),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "batch": batch,
        "steps": len(times),
        "warmup": a.warmup,
        "median_ms": med,
        "min_ms": min(times),
        "samples_per_s": batch / (med / 1e3),
        "times_ms": times,
        "losses": losses,
    }
    print(
        f"pytorch {torch.__version__}: batch {batch}, {result['threads']} threads, median step "
        f"{med:.0f} ms over {len(times)} steps ({result['samples_per_s']:.2f} samples/s), "
        f"first loss {losses[0]['total']:.4f}"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=1))
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check", help="parity with bevgraph's outputs")
    c.add_argument("dir")
    c.add_argument("--tol", type=float, default=1e-4)
    b = sub.add_parser("bench", help="forward latency")
    b.add_argument("dir")
    b.add_argument("--threads", type=int, required=True)
    b.add_argument("--runs", type=int, default=10)
    b.add_argument("--warmup", type=int, default=2)
    b.add_argument("--channels-last", action="store_true")
    b.add_argument("--json")
    t = sub.add_parser("train-bench", help="training step time (bevgraph bench train's batches)")
    t.add_argument("dir")
    t.add_argument("--threads", type=int, required=True)
    t.add_argument("--warmup", type=int, default=2)
    t.add_argument("--channels-last", action="store_true")
    t.add_argument("--json")
    f = sub.add_parser("flops", help="floating-point operations of forward and backward")
    f.add_argument("dir")
    f.add_argument("--json")
    r = sub.add_parser("torchvision-resnet", help="a torchvision-layout ResNet checkpoint")
    r.add_argument("out")
    r.add_argument("--block", choices=["basic", "bottleneck"], default="basic")
    r.add_argument("--layers", default="1,1,1,1")
    r.add_argument("--width", type=int, default=8)
    r.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    return {
        "check": cmd_check,
        "bench": cmd_bench,
        "train-bench": cmd_train_bench,
        "flops": cmd_flops,
        "torchvision-resnet": cmd_torchvision_resnet,
    }[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
