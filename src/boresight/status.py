"""Per-element status codes.

Every batch routine returns, next to its numbers, one status per element; a
bad element never raises and never hides as a silent NaN (docs/model.md §6).  The
codes are small integers in arrays and strings in files.
"""

from __future__ import annotations

import numpy as np

OK = 0
NO_INTERSECTION = 1
BEHIND_CAMERA = 2
INVALID_INPUT = 3
BEYOND_HORIZON = 4
OUTSIDE_IMAGE = 5
NOT_CONVERGED = 6
OUTSIDE_DEM = 7
NODATA = 8
OCCLUDED = 9
KLV_GAP = 10  # a video frame with no KLV packet close enough on both sides: no pose is invented
FEW_LOOKS = 11  # triangulation: fewer than two usable looks at the target
WEAK_GEOMETRY = 12  # triangulation: the looks' intersection angle is too small to fix the depth
LOOKS_DISAGREE = (
    13  # triangulation: the looks fit no one point (their χ² far above its degrees of freedom)
)

NAMES: dict[int, str] = {
    OK: "ok",
    NO_INTERSECTION: "no_intersection",
    BEHIND_CAMERA: "behind_camera",
    INVALID_INPUT: "invalid_input",
    BEYOND_HORIZON: "beyond_horizon",
    OUTSIDE_IMAGE: "outside_image",
    NOT_CONVERGED: "not_converged",
    OUTSIDE_DEM: "outside_dem",
    NODATA: "nodata",
    OCCLUDED: "occluded",
    KLV_GAP: "klv_gap",
    FEW_LOOKS: "few_looks",
    WEAK_GEOMETRY: "weak_geometry",
    LOOKS_DISAGREE: "looks_disagree",
}

_NAME_ARRAY = np.array([NAMES[k] for k in sorted(NAMES)], dtype=object)


def names(codes: np.ndarray) -> np.ndarray:
    """Map an integer status array to an object array of status names.

    >>> names(np.array([0, 1, 2])).tolist()
    ['ok', 'no_intersection', 'behind_camera']
    """
    return _NAME_ARRAY[np.asarray(codes, dtype=np.int64)]
