"""One frame's geometry as the ortho kernels take it (:class:`FrameGeometry`), made by
:func:`boresight.orthorectify.geometry.frame_geometry`: a module of its own, below the projection
(:mod:`~boresight.orthorectify.geometry`) and the occlusion test (:mod:`~boresight.orthorectify.occlusion`) that
both read it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FrameGeometry"]


@dataclass
class FrameGeometry:
    """Everything the kernels need of one frame, computed once."""

    centre: np.ndarray
    rt: np.ndarray
    axes: np.ndarray
    intr: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    lat: float
    h_cam: float
    n_geoid: float
    atm: object
    table_cache: dict = field(default_factory=dict)
