"""bevgraph from Python: the exact metrics of the STSU reference code (protocol ``stsu-v1``)
and of the OpenLane-V2 devkit's lane terms (``openlane-v2``), bevgraph's scene and dataset
readers, and its models (:class:`Model`: a checkpoint on burn or ONNX Runtime), in process.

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
    "Model",
    "Sample",
    "eval_openlane",
    "eval_stsu",
    "read_image",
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


def read_image(path: PathLike) -> np.ndarray:
    """An image file (JPEG or PNG) decoded as bevgraph decodes it: ``H x W x 3`` uint8 RGB."""
    data, width, height = _native.read_image(os.fspath(path))
    return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()


def _onnxruntime_library() -> Optional[str]:
    """The ONNX Runtime library of the ``onnxruntime`` Python package, if it is installed."""
    import glob
    import importlib.util

    spec = importlib.util.find_spec("onnxruntime")
    if spec is None or spec.origin is None:
        return None
    found = sorted(glob.glob(os.path.join(os.path.dirname(spec.origin), "capi", "libonnxruntime.so*")))
    return found[0] if found else None


class Model:
    """A bevgraph checkpoint (a directory with ``config.json`` and ``model.bpk``: a trained
    run's ``best`` or ``last``, ``models/demo``, or a published STSU model brought in by
    ``bevgraph import stsu``) run on the CPU, as ``bevgraph predict`` runs it.

    ``engine="burn"`` (the default) runs it in burn, as ``bevgraph predict`` does by default;
    ``engine="ort"`` in ONNX Runtime, as ``bevgraph predict --engine ort`` does: the
    checkpoint exported in memory, or the model file ``onnx`` written by ``bevgraph export``
    for it, on the library ``ort_library`` (default: ``$ORT_DYLIB_PATH``, else the one of
    the ``onnxruntime`` Python package when it is installed, else
    ``.cache/onnxruntime/libonnxruntime.so`` of a bevgraph checkout), with ``threads``
    threads inside an operator (0: all cores; burn always uses every core). The interpreter
    lock is released while the model loads and predicts. ``config`` is the checkpoint's
    ``config.json`` as a dict.

    Not yet: the refinement net's semantic map."""

    def __init__(self, checkpoint: PathLike, *, engine: str = "burn", onnx: Optional[PathLike] = None,
                 ort_library: Optional[PathLike] = None, threads: int = 0) -> None:
        self.checkpoint = os.fspath(checkpoint)
        library = os.fspath(ort_library) if ort_library is not None else None
        if engine == "ort" and library is None and not os.environ.get("ORT_DYLIB_PATH"):
            library = _onnxruntime_library()
        try:
            self._native = _native._Model(self.checkpoint, engine, os.fspath(onnx) if onnx is not None else None,
                                          library, int(threads))
        except BevgraphError as e:
            if str(e).startswith("no ONNX Runtime library"):
                raise BevgraphError(f"{e} (or: pip install onnxruntime)") from None
            raise
        self.engine: str = self._native.engine
        self.config: Dict[str, Any] = json.loads(self._native.config_json())

    def predict(self, images: Sequence[Union[PathLike, np.ndarray]], *, camera: Optional[Dict[str, float]] = None,
                camera_height: float = 1.51, left_hand_traffic: bool = False,
                tokens: Optional[Sequence[str]] = None, batch: int = 4) -> List[Dict[str, Any]]:
        """The scenes of ``images``: image files, or ``H x W x 3`` uint8 RGB arrays.

        ``camera`` gives the intrinsics ``fx, fy, cx, cy`` (pixels, at the image's size, or
        at ``width x height`` when those are given too); without it, nuScenes CAM_FRONT
        scaled to each image, as ``bevgraph predict`` assumes. ``camera_height`` is the
        camera's height above the ground in metres; ``left_hand_traffic`` picks the second
        query set. Tokens default to the file stems (``image-<k>`` for arrays). Returns
        scenes as :func:`read_scenes` gives them: lanes with scores, edges, the association
        matrix and objects, in metres in the camera's BEV frame."""
        if isinstance(images, (str, os.PathLike, np.ndarray)):
            raise TypeError("images: expected a list of images (paths or arrays), got one: wrap it in a list")
        cam = None
        if camera is not None:
            known = {"fx", "fy", "cx", "cy", "width", "height"}
            unknown = set(camera) - known
            if unknown:
                raise BevgraphError(f"camera: unknown fields {sorted(unknown)} (known: fx, fy, cx, cy, width, height)")
            try:
                cam = (float(camera["fx"]), float(camera["fy"]), float(camera["cx"]), float(camera["cy"]),
                       int(camera.get("width", 0)), int(camera.get("height", 0)))
            except KeyError as e:
                raise BevgraphError(f"camera: missing field {e.args[0]!r} (fx, fy, cx, cy are needed)") from None
        if tokens is not None and len(tokens) != len(images):
            raise BevgraphError(f"tokens: {len(tokens)} tokens for {len(images)} images")
        jobs = []
        for k, image in enumerate(images):
            if isinstance(image, (str, os.PathLike)):
                path = os.fspath(image)
                token = os.path.splitext(os.path.basename(path))[0]
                source: Any = path
            else:
                a = np.asarray(image)
                if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
                    raise BevgraphError(f"images[{k}]: expected an H x W x 3 uint8 RGB array, found {a.dtype} {a.shape}")
                token = f"image-{k}"
                source = (np.ascontiguousarray(a).tobytes(), int(a.shape[1]), int(a.shape[0]))
            if tokens is not None:
                token = tokens[k]
            jobs.append((token, source, cam))
        text = self._native.predict_json(jobs, float(camera_height), bool(left_hand_traffic), int(batch))
        return [_arrays(s) for s in json.loads(text)]

