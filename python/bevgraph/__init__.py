"""bevgraph from Python: the exact metrics of the STSU reference code (protocol ``stsu-v1``)
and of the OpenLane-V2 devkit's lane terms (``openlane-v2``), and bevgraph's scene and
dataset readers, in process.

Scenes are dicts as in bevgraph's scene files (docs/formats.md §1)::

    {"token": "abc",
     "lanes": [{"points": np.array([[x, z], ...]), "score": 0.9}, ...],
     "edges": [[0, 1], ...],
     "association": np.array(...),          # optional, N x N
     "objects": [{"class": "car", "center": np.array([x, z]), "length": 4.5,
                  "width": 1.9, "yaw": 1.57, "score": 0.8}, ...]}

Anything a scene holds may be a numpy array or a list. Scenes handed over in memory are
read by the same reader as a file (its checks, its messages); errors raise
:class:`BevgraphError` (a ``ValueError``) with bevgraph's message, which names the file (or
``<memory>``), the line and the field.
"""

from __future__ import annotations

import copy
import json
import os
from typing import Any, Dict, Iterator, List, Optional, Sequence, Union

import numpy as np

from ._bevgraph import BevgraphError, __version__
from . import _bevgraph as _native

__all__ = [
    "BevgraphError",
    "Dataset",
    "Sample",
    "eval_openlane",
    "eval_stsu",
    "read_scenes",
    "write_scenes",
    "__version__",
]

PathLike = Union[str, "os.PathLike[str]"]
Scenes = Union[PathLike, Sequence[Dict[str, Any]]]


def _plain(value: Any) -> Any:
    """numpy values as JSON can hold them (for ``json.dumps``)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot hand {type(value).__name__} to bevgraph: expected numbers, lists, dicts or numpy arrays")


def _source(scenes: Scenes, what: str):
    """A path (str) or the scenes as a list, for the native module."""
    if isinstance(scenes, (str, os.PathLike)):
        return os.fspath(scenes)
    if isinstance(scenes, dict):
        raise TypeError(f"{what}: expected a path or a list of scenes, got one scene (a dict): wrap it in a list")
    return scenes if isinstance(scenes, (list, tuple)) else list(scenes)


def _to_json(scenes) -> str:
    """Scenes as the JSON text the scene reader reads (the native module's way for scenes
    it does not read directly: its reader then says what is wrong)."""
    return json.dumps(list(scenes), default=_plain, allow_nan=False)


def _arrays(scene: Dict[str, Any]) -> Dict[str, Any]:
    """A scene read from JSON with its points, centres and association as numpy arrays."""
    for lane in scene.get("lanes", []):
        lane["points"] = np.asarray(lane["points"], dtype=np.float64).reshape(-1, 2)
    for obj in scene.get("objects", []):
        obj["center"] = np.asarray(obj["center"], dtype=np.float64)
    if scene.get("association") is not None:
        n = len(scene["lanes"])
        scene["association"] = np.asarray(scene["association"], dtype=np.float64).reshape(n, n)
    return scene


def _evaluate(gt: Scenes, pred: Scenes, protocol: str, match: Optional[str], empty_gt: Optional[str],
              split: str, allow_missing: bool, threads: int) -> Dict[str, Any]:
    text = _native.evaluate_json(_source(gt, "gt"), split, _source(pred, "pred"), protocol, match,
                                 empty_gt, allow_missing, threads)
    return json.loads(text)


def eval_stsu(gt: Scenes, pred: Scenes, *, protocol: str = "stsu-v1", match: Optional[str] = None,
              empty_gt: Optional[str] = None, split: str = "val", allow_missing: bool = False,
              threads: int = 0) -> Dict[str, Any]:
    """Scores predictions against ground truth by the STSU reference code's metrics.

    ``gt`` is a scene file, a dataset directory (its ``split``: train, val, unassigned or
    all) or a list of scenes; ``pred`` a scene file or a list of scenes, paired with the
    ground truth by token. ``protocol`` is a built-in name or a protocol TOML file;
    ``match`` ("mean-squared" or "l1") and ``empty_gt`` ("skip" or "count") override it.
    ``threads`` = 0 uses every core. Returns the report ``bevgraph eval --json`` writes, as
    a dict (fractions in [0, 1]), equal to it to the bit.
    """
    return _evaluate(gt, pred, protocol, match, empty_gt, split, allow_missing, threads)


def eval_openlane(gt: Scenes, pred: Scenes, *, split: str = "val", allow_missing: bool = False,
                  threads: int = 0) -> Dict[str, Any]:
    """:func:`eval_stsu` with protocol ``openlane-v2`` (DET_l and TOP_ll as devkit 2.1.0
    computes them on the lanes given)."""
    return _evaluate(gt, pred, "openlane-v2", None, None, split, allow_missing, threads)


def read_scenes(path: PathLike, *, kind: str = "prediction",
                classes: Sequence[str] = ()) -> List[Dict[str, Any]]:
    """The scenes of a scene file (JSON Lines or JSON), checked as ``kind``
    ("prediction" or "ground_truth"), objects of ``classes`` only (default: the reference
    code's eight nuScenes classes); points, centres and associations as numpy arrays."""
    text = _native.read_scenes_json(os.fspath(path), kind, list(classes))
    return [_arrays(s) for s in json.loads(text)]


def write_scenes(path: PathLike, scenes: Sequence[Dict[str, Any]], *, kind: str = "prediction",
                 classes: Sequence[str] = ()) -> None:
    """Checks ``scenes`` as :func:`read_scenes` would read them and writes them to ``path``
    as JSON Lines, atomically (a reader sees the old file or the whole new one)."""
    if isinstance(scenes, dict):
        raise TypeError("scenes: expected a list of scenes, got one scene (a dict): wrap it in a list")
    _native.write_scenes_json(os.fspath(path), _to_json(scenes), kind, list(classes))


class Sample:
    """One sample of a :class:`Dataset`: ``token``, ``split``, ``image`` (the image file's
    absolute path), ``camera`` (``fx, fy, cx, cy, width, height``), ``camera_height``,
    ``pitch``, ``roll``, ``left_hand_traffic``, ``global_pose`` (None, or ``map`` and the
    2 x 3 ``bev_to_map`` array) and ``scene`` (its ground truth, as :func:`read_scenes`
    gives scenes)."""

    __slots__ = ("token", "split", "image", "camera", "camera_height", "pitch", "roll",
                 "left_hand_traffic", "global_pose", "scene")

    def __init__(self, record: Dict[str, Any], root: str) -> None:
        self.token: str = record["token"]
        self.split: str = record["split"]
        self.image: str = os.path.join(root, record["image"])
        self.camera: Dict[str, float] = record["camera"]
        self.camera_height: float = record["camera_height"]
        self.pitch: float = record["pitch"]
        self.roll: float = record["roll"]
        self.left_hand_traffic: bool = record["left_hand_traffic"]
        pose = record.get("global")
        if pose is not None:
            pose = {"map": pose["map"], "bev_to_map": np.asarray(pose["bev_to_map"], dtype=np.float64)}
        self.global_pose: Optional[Dict[str, Any]] = pose
        self.scene: Dict[str, Any] = _arrays(copy.deepcopy(record["scene"]))

    def __repr__(self) -> str:
        return f"Sample(token={self.token!r}, split={self.split!r}, lanes={len(self.scene['lanes'])}, objects={len(self.scene['objects'])})"


class Dataset:
    """A bevgraph dataset directory (``dataset.json`` and ``samples.jsonl``), opened and
    validated as ``bevgraph`` opens it; iterate it for its :class:`Sample` s (in file
    order), or index it. ``meta`` is ``dataset.json`` as a dict."""

    def __init__(self, path: PathLike) -> None:
        self.path = os.path.abspath(os.fspath(path))
        meta, samples = _native.open_dataset_json(self.path)
        self.meta: Dict[str, Any] = json.loads(meta)
        self._records: List[Dict[str, Any]] = json.loads(samples)

    def __len__(self) -> int:
        return len(self._records)

    def __getitem__(self, index: int) -> Sample:
        return Sample(self._records[index], self.path)

    def __iter__(self) -> Iterator[Sample]:
        for r in self._records:
            yield Sample(r, self.path)

    def split(self, name: str) -> List[Sample]:
        """The samples of one split (train, val or unassigned)."""
        return [Sample(r, self.path) for r in self._records if r["split"] == name]
