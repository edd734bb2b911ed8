"""Type stubs of the compiled core (crates/py_shapeservo)."""

import numpy as np
from numpy.typing import NDArray

__version__: str
DEFAULT_INIT_BENDING: float
PARALLEL_THRESHOLD: int

_F = NDArray[np.float64]
_I = NDArray[np.int64]

class TemplateCore:
    def __init__(self, rest: _F, triangles: _I | None, bending: float) -> None: ...
    @staticmethod
    def grid(rows: int, cols: int, width: float, height: float, bending: float) -> TemplateCore: ...
    @property
    def rest(self) -> _F: ...
    @property
    def triangles(self) -> _I: ...
    @property
    def edges_a(self) -> _I: ...
    @property
    def edges_b(self) -> _I: ...
    @property
    def bending(self) -> float: ...
    @property
    def n_groups(self) -> int: ...
    def constraint_arrays(self) -> tuple[_I, list[float], list[float], list[int]]: ...

class TrackerCore:
    def __init__(
        self,
        template: TemplateCore,
        *,
        max_iters: int,
        solver_iters: int,
        eps: float,
        damping: float,
        init_bending: float,
    ) -> None: ...
    def track(self, ids: _I, rays: _F, known_ids: _I, known_points: _F) -> tuple[_F, int, float, bool, bool]: ...
    def infer(
        self, ids: _I, rays: _F, known_ids: _I, known_points: _F, *, max_iters: int, eps: float
    ) -> tuple[_F, int, float, bool, bool]: ...
    def reset(self, shape: _F) -> None: ...
    @property
    def shape(self) -> _F: ...

class ControllerCore:
    def __init__(
        self,
        template: TemplateCore,
        patch_ids: list[_I],
        patch_points: list[_F],
        *,
        lam: float,
        solver_iters: int,
        eps_c: float,
        max_step_m: float,
        max_step_rad: float,
    ) -> None: ...
    def step(self, tracked: _F, desired: _F, camera_from_ee: _F) -> tuple[_F, _F, _F, _F, bool]: ...

def rigid_fit(source: _F, target: _F) -> _F: ...
def pose_error(transform: _F) -> _F: ...
def from_pose_error(error: _F) -> _F: ...
