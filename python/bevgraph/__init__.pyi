import os
from typing import Any, Dict, Iterator, List, Optional, Sequence, Union

import numpy as np

__version__: str

PathLike = Union[str, os.PathLike[str]]
Scene = Dict[str, Any]
Scenes = Union[PathLike, Sequence[Scene]]

class BevgraphError(ValueError): ...

def eval_stsu(
    gt: Scenes,
    pred: Scenes,
    *,
    protocol: str = "stsu-v1",
    match: Optional[str] = None,
    empty_gt: Optional[str] = None,
    split: str = "val",
    allow_missing: bool = False,
    threads: int = 0,
) -> Dict[str, Any]: ...
def eval_openlane(
    gt: Scenes,
    pred: Scenes,
    *,
    split: str = "val",
    allow_missing: bool = False,
    threads: int = 0,
) -> Dict[str, Any]: ...
def read_scenes(path: PathLike, *, kind: str = "prediction", classes: Sequence[str] = ()) -> List[Scene]: ...
def write_scenes(
    path: PathLike, scenes: Sequence[Scene], *, kind: str = "prediction", classes: Sequence[str] = ()
) -> None: ...

def read_image(path: PathLike) -> np.ndarray: ...

class Sample:
    token: str
    split: str
    image: str
    camera: Dict[str, float]
    camera_height: float
    pitch: float
    roll: float
    left_hand_traffic: bool
    global_pose: Optional[Dict[str, Any]]
    scene: Scene

class Dataset:
    path: str
    meta: Dict[str, Any]
    def __init__(self, path: PathLike) -> None: ...
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> Sample: ...
    def __iter__(self) -> Iterator[Sample]: ...
    def split(self, name: str) -> List[Sample]: ...

class Model:
    checkpoint: str
    engine: str
    config: Dict[str, Any]
    def __init__(
        self,
        checkpoint: PathLike,
        *,
        engine: str = "burn",
        onnx: Optional[PathLike] = None,
        ort_library: Optional[PathLike] = None,
        threads: int = 0,
    ) -> None: ...
    def predict(
        self,
        images: Sequence[Union[PathLike, np.ndarray]],
        *,
        camera: Optional[Dict[str, float]] = None,
        camera_height: float = 1.51,
        left_hand_traffic: bool = False,
        tokens: Optional[Sequence[str]] = None,
        batch: int = 4,
    ) -> List[Scene]: ...
