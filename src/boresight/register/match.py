"""Match a camera frame to its predicted view, coarse to fine (OpenCV).

1. **Global shift** on a downsampled pair (phase correlation): how far the frame is from the prediction.
2. **Features**: SIFT on both, Lowe's ratio test, matches gated by the global shift, then a homography by
   USAC MAGSAC++.  An error of the camera's *orientation* maps the predicted view to the frame by exactly a
   homography (a rotation about the projection centre), whatever the relief: so a homography is the right
   global model, and what it leaves is parallax from position errors and DEM errors.
3. **Local refinement**: the frame warped onto the prediction by that homography, then tiled phase
   correlation on a regular grid: each tile that matches is one observation — its centre in the predicted view
   (whose ground point is known from the rendering) and where that centre is in the frame, to a fraction of
   a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MatchOptions", "FrameMatch", "match_frame", "cv2_or_fail"]


def cv2_or_fail():
    """OpenCV, or an InputError saying how to install it."""
    from boresight.errors import extra_or_fail

    return extra_or_fail("cv2", "registration", "OpenCV", "register", "opencv-python-headless")


@dataclass(frozen=True)
class MatchOptions:
    """Matching parameters (docs/register.md lists them with their defaults).

    Attributes
    ----------
    max_shift_frac : float
        The largest error looked for, as a fraction of the frame's width: feature matches whose displacement
        differs from the global shift by more are discarded.
    ratio : float
        Lowe's ratio test.
    ransac_px : float
        MAGSAC's inlier threshold, px.
    tile_px, step_px : int or None
        Tile size and spacing of the local refinement; None: 64 and 48 px for a (working) frame 480 px wide or
        more, 32 and 24 px for a narrower one.
    min_response : float
        A tile's phase-correlation peak (0…1) below this is not a match.
    min_ecc : float
        Nor is a tile whose correlation after the ECC refinement is below this.
    highpass_px : float
        The tiles are compared after subtracting a Gaussian blur of this σ (px): shading under different suns
        varies at the DEM's scale, the reference's texture is finer. 0: off.
    min_features : int
        Fewer homography inliers than this: the frame is refused (``too_few_matches``).
    min_tiles : int
        Fewer matched tiles than this: refused (``too_few_matches``).
    min_spread : float
        The matched tiles' convex hull covers less than this share of the frame: refused (``poor_spread``).
    min_agree : float
        Fewer than this share of the matched tiles agree with the homography (``outlier_px``): refused
        (``matches_disagree``).
    min_inlier_share : float
        Fewer than this share of the feature and coarse-tile matches are inliers of the homography: refused
        (``matches_disagree``; a DEM's parallax alone leaves 40–70 % of them within ``ransac_px``).
    work_px : int
        Frames wider than this are matched binned by the smallest integer factor that brings them to it (the
        predicted view rendered at the binned resolution): a reference's texture is coarse at these
        ranges, and the render's cost goes with its pixels.
    max_chi2 : float
        A frame whose matches scatter about one homography more than this reduced χ² (whitened by their pixel
        and ground σ) is refused (``chi2_high``).
    outlier_px : float
        A tile is an outlier where its offset from the homography (after the median) exceeds 5 robust σ of
        all tiles' offsets, and this (px) at least.
    """

    max_shift_frac: float = 0.1
    ratio: float = 0.8
    ransac_px: float = 3.0
    tile_px: int | None = None
    step_px: int | None = None
    min_response: float = 0.08
    min_ecc: float = 0.6
    highpass_px: float = 0.0
    min_features: int = 25
    min_tiles: int = 15
    min_spread: float = 0.25
    min_agree: float = 0.5
    min_inlier_share: float = 0.35
    outlier_px: float = 2.0
    max_chi2: float = 4.0
    work_px: int = 800


def _tiles_for(o, cols: int) -> tuple[int, int]:
    t = o.tile_px or (64 if cols >= 480 else 32)
    return t, o.step_px or (3 * t) // 4


@dataclass
class FrameMatch:
    """One frame's matches (tile observations) and why it is refused, if it is.

    Attributes
    ----------
    u_px, v_px : ndarray
        Where each tile's centre is in the frame.
    pred_u_px, pred_v_px : ndarray
        The tile's centre in the predicted view (integer pixels).
    response : ndarray
        Phase-correlation peak of each tile (0…1).
    sigma_px : ndarray
        Each tile's match σ, px per axis (:func:`_translation_sigma`).
    residual_px : ndarray, shape (K, 2)
        Each tile's offset from the homography, px (parallax and match error).
    homography : ndarray (3, 3) or None
        Predicted view → frame.
    n_features, n_tile_pairs, n_gated, n_inliers : int
        SIFT matches after the ratio test; correlated coarse tiles; the correspondences of both within the
        search radius; those MAGSAC keeps as inliers of one homography.
    shift_px : (float, float)
        The global shift (frame − prediction), px.
    refused : str or None
        ``too_few_matches``, ``poor_spread``, ``matches_disagree`` (or set later: ``chi2_high``).
    reason : str
        The refusal said with its figures.
    """

    u_px: np.ndarray = field(default_factory=lambda: np.empty(0))
    v_px: np.ndarray = field(default_factory=lambda: np.empty(0))
    pred_u_px: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=int))
    pred_v_px: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=int))
    response: np.ndarray = field(default_factory=lambda: np.empty(0))
    residual_px: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    sigma_px: np.ndarray = field(default_factory=lambda: np.empty(0))
    homography: np.ndarray | None = None
    n_features: int = 0
    n_gated: int = 0
    n_inliers: int = 0
    n_tile_pairs: int = 0
    n_tiles_tried: int = 0
    shift_px: tuple = (0.0, 0.0)
    spread: float = 0.0
    agree: float = 0.0
    refused: str | None = None
    reason: str = ""

    def refuse(self, code: str, reason: str) -> FrameMatch:
        self.refused, self.reason = code, reason
        return self

    @property
    def n(self) -> int:
        return int(self.u_px.size)


def to_8bit(image: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """*image* stretched to 8 bits between its 0.5th and 99.5th percentiles (of the *valid* pixels), then
    local contrast equalised (CLAHE): a frame and a prediction differ in haze, sun and sensor response."""
    cv2 = cv2_or_fail()
    img = np.asarray(image, dtype=np.float64)
    sel = img[valid] if valid is not None and np.any(valid) else img[np.isfinite(img)]
    lo, hi = np.percentile(sel, [0.5, 99.5]) if sel.size else (0.0, 1.0)
    scaled = np.clip((np.nan_to_num(img, nan=lo) - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255)
    out = scaled.astype(np.uint8)
    return cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(out)


def _global_shift(a8, p8, factor: int = 4):
    cv2 = cv2_or_fail()
    small = (max(a8.shape[1] // factor, 16), max(a8.shape[0] // factor, 16))
    a = cv2.resize(a8, small, interpolation=cv2.INTER_AREA).astype(np.float64)
    p = cv2.resize(p8, small, interpolation=cv2.INTER_AREA).astype(np.float64)
    win = cv2.createHanningWindow(small, cv2.CV_64F)
    (dx, dy), resp = cv2.phaseCorrelate(p, a, win)
    sx = a8.shape[1] / small[0]
    sy = a8.shape[0] / small[1]
    return dx * sx, dy * sy, resp


def match_frame(frame_image, view, options: MatchOptions = MatchOptions()) -> FrameMatch:
    """Match a frame (a 2-D array) to its predicted :class:`~boresight.register.render.View`."""
    cv2 = cv2_or_fail()
    o = options
    fm = FrameMatch()
    rows, cols = view.shape
    if frame_image.shape != (rows, cols):
        from boresight.errors import InputError

        raise InputError(
            f"frame image {frame_image.shape} ≠ the camera's {(rows, cols)} (rows, cols)"
        )
    valid_a = np.isfinite(frame_image)
    a8 = to_8bit(frame_image, valid_a)
    p8 = to_8bit(view.image, view.ground)
    dx, dy, _ = _global_shift(a8, p8)
    fm.shift_px = (float(dx), float(dy))

    pp, pa = _sift_pairs(a8, p8, valid_a, view.ground, (dx, dy), o, fm)
    cp, ca = _coarse_tile_pairs(a8, p8, valid_a, view.ground, (dx, dy), o)
    fm.n_tile_pairs = len(cp)
    pp, pa = np.concatenate([pp, cp]), np.concatenate([pa, ca])
    fm.n_gated = len(pp)
    if fm.n_gated < o.min_features:
        return fm.refuse(
            "too_few_matches",
            f"{fm.n_features} SIFT matches and {fm.n_tile_pairs} correlated tiles within "
            f"{o.max_shift_frac * cols:.0f} px of the prediction (< {o.min_features} together)",
        )
    h, inl = cv2.findHomography(
        pp, pa, cv2.USAC_MAGSAC, o.ransac_px, maxIters=10000, confidence=0.9999
    )
    if h is None:
        return fm.refuse("too_few_matches", "no homography fits the matches")
    fm.n_inliers = int(inl.sum())
    fm.homography = h
    if fm.n_inliers < o.min_features:
        return fm.refuse(
            "too_few_matches",
            f"{fm.n_inliers} matches agree on one homography (< {o.min_features})",
        )
    if fm.n_inliers < o.min_inlier_share * fm.n_gated:
        return fm.refuse(
            "matches_disagree",
            f"only {fm.n_inliers} of {fm.n_gated} matches agree on one homography "
            f"(< {o.min_inlier_share:.0%})",
        )
    return _tiles(frame_image, a8, view, h, fm, o)


def _sift_pairs(a8, p8, valid_a, ground, shift, o: MatchOptions, fm: FrameMatch):
    """SIFT matches (predicted, frame) that pass the ratio test and lie within the search radius of the
    global shift (or of no shift, whichever keeps more: a wrong global shift must not discard them all)."""
    cv2 = cv2_or_fail()
    sift = cv2.SIFT_create(nfeatures=4000)
    kp_p, des_p = sift.detectAndCompute(p8, ground.astype(np.uint8) * 255)
    kp_a, des_a = sift.detectAndCompute(a8, valid_a.astype(np.uint8) * 255)
    empty = np.empty((0, 2), np.float32)
    if des_p is None or des_a is None or len(kp_p) < 2 or len(kp_a) < 2:
        return empty, empty
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des_p, des_a, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < o.ratio * m[1].distance]
    fm.n_features = len(good)
    if not good:
        return empty, empty
    pp = np.float32([kp_p[m.queryIdx].pt for m in good])
    pa = np.float32([kp_a[m.trainIdx].pt for m in good])
    radius = o.max_shift_frac * a8.shape[1]
    d = pa - pp
    gate = np.hypot(d[:, 0] - shift[0], d[:, 1] - shift[1]) < radius
    raw = np.hypot(d[:, 0], d[:, 1]) < radius
    keep = raw if raw.sum() > gate.sum() else gate
    return pp[keep], pa[keep]


def _coarse_tile_pairs(a8, p8, valid_a, ground, shift, o: MatchOptions):
    """Correspondences from phase correlation of large tiles, each frame tile taken at the global shift:
    what the homography rests on where the texture is too smooth for SIFT (a 30 m reference seen at 3 m)."""
    cv2 = cv2_or_fail()
    rows, cols = p8.shape
    t = 2 * _tiles_for(o, p8.shape[1])[0]
    win = cv2.createHanningWindow((t, t), cv2.CV_64F)
    sx, sy = int(round(shift[0])), int(round(shift[1]))
    pp, pa = [], []
    for v0 in range(0, rows - t + 1, t // 2):
        for u0 in range(0, cols - t + 1, t // 2):
            a0, b0 = v0 + sy, u0 + sx
            if a0 < 0 or b0 < 0 or a0 + t > rows or b0 + t > cols:
                continue
            sp = (slice(v0, v0 + t), slice(u0, u0 + t))
            sa = (slice(a0, a0 + t), slice(b0, b0 + t))
            if not (ground[sp].all() and valid_a[sa].all()):
                continue
            p_t = p8[sp].astype(np.float64)
            a_t = a8[sa].astype(np.float64)
            if p_t.std() < 1 or a_t.std() < 1:
                continue
            (dx, dy), r = cv2.phaseCorrelate(p_t, a_t, win)
            if r < 2 * o.min_response or abs(dx) > t / 4 or abs(dy) > t / 4:
                continue
            c = (u0 + t / 2, v0 + t / 2)
            pp.append(c)
            pa.append((c[0] + sx + dx, c[1] + sy + dy))
    return np.float32(pp).reshape(-1, 2), np.float32(pa).reshape(-1, 2)


def _tiles(frame_image, a8, view, h, fm: FrameMatch, o: MatchOptions) -> FrameMatch:
    cv2 = cv2_or_fail()
    rows, cols = view.shape
    a = np.nan_to_num(np.asarray(frame_image, dtype=np.float64), nan=float(np.nanmean(frame_image)))
    warped = cv2.warpPerspective(a, h, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderValue=np.nan)  # fmt: skip
    inside = cv2.warpPerspective(np.ones((rows, cols), np.uint8), h, (cols, rows),
                                 flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderValue=0)  # fmt: skip
    pred = view.image.astype(np.float64)
    if o.highpass_px > 0:  # shading differs at the DEM's scale, the reference's texture is finer
        warped, pred = _highpass(warped, o.highpass_px), _highpass(pred, o.highpass_px)
    ground = view.ground
    occl = _range_breaks(view.slant_range)
    t, step = _tiles_for(o, cols)
    half = t // 2
    win = cv2.createHanningWindow((t, t), cv2.CV_64F)
    us, vs, du, dv, resp, sig = [], [], [], [], [], []
    tried = 0
    for v0 in range(0, rows - t + 1, step):
        for u0 in range(0, cols - t + 1, step):
            sl = (slice(v0, v0 + t), slice(u0, u0 + t))
            if not (ground[sl].all() and inside[sl].all()) or occl[sl].any():
                continue
            tried += 1
            p_t, w_t = pred[sl], warped[sl]
            if p_t.std() < 1e-6 or w_t.std() < 1e-6:
                continue
            p_n = (p_t - p_t.mean()) / p_t.std()
            w_n = (w_t - w_t.mean()) / w_t.std()
            (sx, sy), r = cv2.phaseCorrelate(p_n, w_n, win)
            if r < o.min_response or abs(sx) > half / 2 or abs(sy) > half / 2:
                continue
            # phase correlation's sub-pixel peak is biased by up to a quarter pixel: ECC (gradient-based,
            # translation only) from there
            warp = np.array([[1, 0, sx], [0, 1, sy]], np.float32)
            try:
                cc, warp = cv2.findTransformECC(
                    p_n.astype(np.float32), w_n.astype(np.float32), warp, cv2.MOTION_TRANSLATION,
                    _ECC_STOP, None, 5,
                )  # fmt: skip
            except cv2.error:  # no convergence: not a match
                continue
            sx, sy = float(warp[0, 2]), float(warp[1, 2])
            if cc < o.min_ecc or abs(sx) > half / 2 or abs(sy) > half / 2:
                continue
            sig.append(_translation_sigma(p_n, w_n, warp))
            us.append(u0 + half)
            vs.append(v0 + half)
            du.append(sx)
            dv.append(sy)
            resp.append(cc)
    fm.n_tiles_tried = tried
    if len(us) < o.min_tiles:
        return fm.refuse(
            "too_few_matches",
            f"{len(us)} of {tried} tiles of the predicted view match the frame (< {o.min_tiles})",
        )
    pu, pv = np.array(us), np.array(vs)
    d = np.stack([du, dv], axis=1)
    med = np.median(d, axis=0)
    off = np.hypot(*(d - med).T)
    limit = max(
        o.outlier_px, 5.0 * 1.4826 * float(np.median(off)) / 1.1774
    )  # MAD of a 2-D radius → σ
    agree = off < limit
    fm.agree = float(agree.mean())
    if fm.agree < o.min_agree:
        return fm.refuse(
            "matches_disagree",
            f"only {int(agree.sum())} of {agree.size} matched tiles are within {limit:.2g} px of the "
            f"homography (< {o.min_agree:.0%})",
        )
    pu, pv, d, resp = pu[agree], pv[agree], d[agree], np.asarray(resp)[agree]
    fm.sigma_px = np.asarray(sig)[agree]
    # the tile centre moved by the measured offset, then through the homography into the frame
    src = np.stack([pu + d[:, 0], pv + d[:, 1]], axis=1).astype(np.float64).reshape(-1, 1, 2)
    dst = cv2.perspectiveTransform(src, h).reshape(-1, 2)
    fm.u_px, fm.v_px = dst[:, 0], dst[:, 1]
    fm.pred_u_px, fm.pred_v_px = pu, pv
    fm.response = resp
    fm.residual_px = d
    fm.spread = _spread(pu, pv, cols, rows)
    if fm.spread < o.min_spread:
        return fm.refuse(
            "poor_spread",
            f"the matched tiles cover {fm.spread:.0%} of the frame (convex hull; < {o.min_spread:.0%})",
        )
    return fm


#: the floor of a tile's match σ, px
MIN_SIGMA_PX = 0.05


def _translation_sigma(p_n, w_n, warp) -> float:
    """A tile match's σ per axis, px: the Cramér–Rao bound of a translation between two images,
    ``Cov = σ_r² (Σ ∇P ∇Pᵀ)⁻¹`` (σ_r the residual of the aligned tiles, over the tile's inner part), as the
    root mean of its two variances; floored at :data:`MIN_SIGMA_PX`."""
    cv2 = cv2_or_fail()
    t = p_n.shape[0]
    aligned = cv2.warpAffine(
        w_n.astype(np.float32), warp, (t, t), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    )
    m = max(t // 8, 2)
    inner = (slice(m, t - m), slice(m, t - m))
    r = (aligned - p_n)[inner]
    gy, gx = np.gradient(p_n)
    gx, gy = gx[inner], gy[inner]
    a = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]])
    try:
        cov = np.var(r) * np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return np.inf
    return max(float(np.sqrt(0.5 * np.trace(cov))), MIN_SIGMA_PX)


_ECC_STOP = (3, 50, 1e-4)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50 iterations, 1e-4 px


def _highpass(img, sigma_px):
    from scipy.ndimage import gaussian_filter

    filled = np.nan_to_num(img, nan=float(np.nanmean(img)))
    return np.where(
        np.isfinite(img), filled - gaussian_filter(filled, sigma_px, mode="nearest"), np.nan
    )


def _range_breaks(slant_range: np.ndarray) -> np.ndarray:
    """Pixels next to an occlusion edge (or the edge of the ground): a jump in range between neighbours far
    above the frame's typical step.  A tile across one holds two surfaces; its ground point is not one."""
    r = np.nan_to_num(slant_range, nan=0.0)
    du = np.abs(np.diff(r, axis=1))
    dv = np.abs(np.diff(r, axis=0))
    typical = np.median(dv[dv > 0]) if np.any(dv > 0) else 1.0
    jump = max(20.0 * typical, 50.0)
    out = np.zeros(r.shape, dtype=bool)
    out[:, 1:] |= du > jump
    out[:, :-1] |= du > jump
    out[1:, :] |= dv > jump
    out[:-1, :] |= dv > jump
    return out


def _spread(u, v, cols, rows) -> float:
    """The convex hull's share of the frame's area."""
    cv2 = cv2_or_fail()
    if u.size < 3:
        return 0.0
    hull = cv2.convexHull(np.stack([u, v], axis=1).astype(np.float32))
    return float(cv2.contourArea(hull)) / float(cols * rows)


def match_direct(frame_image, ortho_image, options: MatchOptions = MatchOptions()):
    """The frame matched straight to the (nadir) orthoimage, without a predicted view: SIFT, the ratio test,
    a MAGSAC++ homography.  Returns (matches after the ratio test, homography inliers, homography or None).

    What registration does *not* do, kept to show why: at 75–85° off nadir the view's tilt (1/cos θ = 3.9–11)
    is beyond what SIFT's descriptors tolerate (≈ 2), so the matches are few and mostly wrong
    (tests/test_register.py::test_direct_matching_against_the_ortho_fails)."""
    cv2 = cv2_or_fail()
    a = np.asarray(frame_image, dtype=np.float64)
    r = np.asarray(ortho_image, dtype=np.float64)
    a8, r8 = to_8bit(a, np.isfinite(a)), to_8bit(r, np.isfinite(r))
    sift = cv2.SIFT_create(nfeatures=4000)
    kp_r, des_r = sift.detectAndCompute(r8, np.isfinite(r).astype(np.uint8) * 255)
    kp_a, des_a = sift.detectAndCompute(a8, None)
    if des_r is None or des_a is None or len(kp_r) < 2 or len(kp_a) < 2:
        return 0, 0, None
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des_r, des_a, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < options.ratio * m[1].distance]
    if len(good) < 4:
        return len(good), 0, None
    pr = np.float32([kp_r[m.queryIdx].pt for m in good])
    pa = np.float32([kp_a[m.trainIdx].pt for m in good])
    h, inl = cv2.findHomography(
        pr, pa, cv2.USAC_MAGSAC, options.ransac_px, maxIters=10000, confidence=0.9999
    )
    return len(good), (0 if inl is None else int(inl.sum())), h
