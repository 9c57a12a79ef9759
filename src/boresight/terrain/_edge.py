"""What the DEM's readers and kernels share, below both: the tolerance at a grid's edge posts."""

#: a point this many cells (or fewer) outside the outer posts is on them (rounding of lat0 + (n − 1)·Δ)
EDGE_CELLS = 1e-9
