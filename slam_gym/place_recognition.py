"""The KLT "virtual place sensor" on ring images (second paper, section V.D).

Section V of the paper compares panoramic images with the Kanade-Lucas-Tomasi tracker: "A total of
100 features are selected from each image and used for comparison"; "the degree of match is the
number of features successfully tracked from one image to the next"; and because two images may be
taken at the same place with different headings, "the test image is rotated until the best match is
found". The output of the sensor is a boolean: has the robot been here before?

On a ring image (``slam_gym.sensors.ring_camera``) a heading change is a circular column shift, so
the rotation search is a search over shifts. Comparing every stored image with KLT would make a
query grow linearly in expensive work, so this module works in two stages:

1. **Candidates.** Each stored place keeps a cheap global descriptor: the magnitudes of the FFT, along
   the columns, of a few downsampled colour column profiles (mean colour of a few row bands per
   column). Magnitudes do not change under a circular shift, so the descriptor is rotation
   invariant. Nodes whose stored pose estimate is incompatible with the current estimate (a
   Mahalanobis gate on the position difference with both covariances) are discarded, the ``K`` most
   recent nodes are excluded, and the ``n_candidates`` nearest by descriptor distance (one
   vectorised distance computation over the places the gate keeps) go on.
2. **KLT test.** For each candidate the circular cross-correlation of the column profiles (the same
   FFTs) proposes coarse shifts; for each proposal the candidate's stored corners (up to
   ``max_corners`` = 100 from ``cv2.goodFeaturesToTrack``, computed once when the place is stored)
   are tracked into the query image rolled by that shift with pyramidal Lucas-Kanade
   (``cv2.calcOpticalFlowPyrLK``), with a forward-backward check; the shift is then refined by the
   median horizontal flow of the tracked features and tested once more. The degree of match is the
   number of features tracked; the best candidate is a revisit when its degree is at least
   ``min_tracked``.

The cost per query is one descriptor (a few FFTs of length W), an O(N) vectorised distance and
gate over the N stored places, and a fixed number of LK calls, so it stays at a few milliseconds
for thousands of places (``benchmarks/place_recognition_query.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from slam_gym import validation as check
from slam_gym.growing_rows import GrowingRows

__all__ = ["PlaceRecognizerConfig", "PlaceRecognizer", "Match"]


@dataclass(frozen=True)
class PlaceRecognizerConfig:
    """Settings of the place recognizer; defaults were chosen from the precision / recall measurement
    in ``tests/test_place_recognition.py`` (office world, default 40 x 256 ring camera).

    - ``max_corners``: features selected per stored image (paper: 100).
    - ``quality_level``, ``min_distance``, ``block_size``: ``cv2.goodFeaturesToTrack`` settings.
    - ``lk_window``, ``lk_levels``, ``lk_iterations``, ``lk_epsilon``: pyramidal Lucas-Kanade window
      (odd pixels), pyramid levels above the base image and stopping criteria.
    - ``fb_threshold``: forward-backward error (pixels) above which a track is rejected.
    - ``max_flow``: largest displacement (pixels) of a tracked feature after the rotation is removed
      (a true revisit only moves features by the small translation between the two poses).
    - ``max_lk_error``: largest LK residual (``err``, mean absolute grey difference in the window).
    - ``min_tracked``: the revisit threshold on the degree of match (features tracked).
    - ``n_candidates``: stored places that get the KLT test per query.
    - ``n_shift_hypotheses``: coarse circular shifts (cross-correlation peaks) tried per candidate,
      best peak first, stopping at the first that reaches ``min_tracked``.
    - ``refine``: re-test at the shift given by the median horizontal flow (when the coarse shift
      reached at least half of ``min_tracked``).
    - ``pretest_corners``: track only the strongest this many corners first and skip the full test
      when, scaled to all corners, they predict under half of ``min_tracked`` (0 = always full).
    - ``profile_bands``: row bands of the colour column profile (descriptor and shift search).
    - ``descriptor_harmonics``: FFT magnitudes kept per profile in the global descriptor.
    - ``max_descriptor_distance``: candidates farther than this (descriptor distance) are skipped.
    - ``gate_chi2``: Mahalanobis gate (chi-square, 2 degrees of freedom) on the position difference
      between the stored and current pose estimates, with the sum of their position covariances;
      ``inf`` disables the gate.
    """

    max_corners: int = 100
    quality_level: float = 0.01
    min_distance: float = 4.0
    block_size: int = 3
    lk_window: int = 11
    lk_levels: int = 2
    lk_iterations: int = 10
    lk_epsilon: float = 0.03
    fb_threshold: float = 1.0
    max_flow: float = 12.0
    max_lk_error: float = 12.0
    min_tracked: int = 30
    n_candidates: int = 5
    n_shift_hypotheses: int = 2
    refine: bool = True
    pretest_corners: int = 25
    profile_bands: int = 4
    descriptor_harmonics: int = 24
    max_descriptor_distance: float = float("inf")
    gate_chi2: float = 13.8

    def __post_init__(self) -> None:
        check.integer("max_corners", self.max_corners, 1, 10000)
        check.number("quality_level", self.quality_level, 0.0, 1.0, low_open=True, high_open=True)
        check.number("min_distance", self.min_distance, 0.0, 1000.0)
        check.integer("block_size", self.block_size, 2, 31)
        check.integer("lk_window", self.lk_window, 3, 101)
        if self.lk_window % 2 == 0:
            raise ValueError(f"lk_window={self.lk_window!r} must be odd (in [3, 101])")
        check.integer("lk_levels", self.lk_levels, 0, 6)
        check.integer("lk_iterations", self.lk_iterations, 1, 1000)
        check.number("lk_epsilon", self.lk_epsilon, 0.0, 10.0, low_open=True)
        check.number("fb_threshold", self.fb_threshold, 0.0, 100.0, low_open=True)
        check.number("max_flow", self.max_flow, 0.0, 1000.0, low_open=True)
        check.number("max_lk_error", self.max_lk_error, 0.0, 255.0, low_open=True)
        check.integer("min_tracked", self.min_tracked, 1, self.max_corners)
        check.integer("n_candidates", self.n_candidates, 1, 1000)
        check.integer("n_shift_hypotheses", self.n_shift_hypotheses, 1, 64)
        check.flag("refine", self.refine)
        check.integer("pretest_corners", self.pretest_corners, 0, self.max_corners)
        check.integer("profile_bands", self.profile_bands, 1, 64)
        check.integer("descriptor_harmonics", self.descriptor_harmonics, 1, 2048)
        if not (isinstance(self.max_descriptor_distance, (int, float)) and self.max_descriptor_distance > 0):
            raise ValueError(f"max_descriptor_distance={self.max_descriptor_distance!r} must lie in (0, inf]")
        if not (isinstance(self.gate_chi2, (int, float)) and not isinstance(self.gate_chi2, bool) and self.gate_chi2 > 0):
            raise ValueError(f"gate_chi2={self.gate_chi2!r} must lie in (0, inf]")


@dataclass(frozen=True)
class Match:
    """A revisit: stored ``node``, ``degree`` (features tracked, the paper's degree of match), the
    circular ``shift`` in columns (``np.roll(query, -shift, axis=1)`` lines the query up with the
    stored image), ``rotation`` = -2 pi shift / W radians, the estimated heading of the query minus
    that of the stored image (wrapped to (-pi, pi]), the number of stored corners tested (``n_features``), the descriptor distance and the
    squared Mahalanobis distance of the pose gate."""

    node: int
    degree: int
    shift: int
    rotation: float
    n_features: int
    descriptor_distance: float
    mahalanobis2: float


class PlaceRecognizer:
    """Stores ring images as places and answers "has the robot been here before?" (section V.D)."""

    def __init__(self, config: PlaceRecognizerConfig | None = None):
        self.config = PlaceRecognizerConfig() if config is None else config
        self._shape: tuple[int, int] | None = None
        self._grey: list[np.ndarray] = []  # circularly padded grey images
        self._corners: list[np.ndarray] = []  # (n, 1, 2) float32 in padded coordinates
        self._profile_fft: list[np.ndarray] = []  # (bands * 3, W) complex
        self._desc: GrowingRows | None = None  # (n, descriptor size) float32, made by the first place
        self._desc_norm2 = GrowingRows(())  # each descriptor's squared norm (float64)
        self._pos = GrowingRows((2,))
        self._cov = GrowingRows((2, 2))
        self._poses: list[np.ndarray] = []
        self._n = 0
        self._pad = 0
        self._lk_criteria = (
            cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT,
            self.config.lk_iterations,
            self.config.lk_epsilon,
        )
        self.last_degrees: list[tuple[int, int, int]] = []  # (node, degree, shift) of the last query

    def __len__(self) -> int:
        return self._n

    # ----------------------------------------------------------------------------------- storage
    def add(self, image: np.ndarray, pose, covariance=None) -> int:
        """Store a place: its image, up to ``max_corners`` corners, its descriptor and pose estimate
        (``covariance``: 2x2 or 3x3, position block used; ``None`` = unknown, never gated out)."""
        grey, profile_fft, desc = self._prepare(image)
        cfg = self.config
        raw = grey[:, self._pad : self._pad + self._shape[1]]
        corners = cv2.goodFeaturesToTrack(
            raw, cfg.max_corners, cfg.quality_level, cfg.min_distance, blockSize=cfg.block_size
        )
        if corners is None:
            corners = np.zeros((0, 1, 2), np.float32)
        corners = corners.astype(np.float32)
        corners[..., 0] += self._pad
        self._grey.append(grey)
        self._corners.append(corners)
        self._profile_fft.append(profile_fft)
        self._append_row(desc, pose, covariance)
        self._n += 1
        return self._n - 1

    def _append_row(self, desc: np.ndarray, pose, covariance) -> None:
        if self._desc is None:
            self._desc = GrowingRows((desc.size,), np.float32)
        self._desc.append(desc)
        self._desc_norm2.append(float(desc.astype(float) @ desc))
        pose = np.asarray(pose, dtype=float).ravel()
        self._poses.append(pose.copy())
        self._pos.append(pose[:2])
        self._cov.append(_position_cov(covariance))

    def image(self, node: int) -> np.ndarray:
        """The stored grey image of ``node`` (unpadded)."""
        return self._grey[node][:, self._pad : self._pad + self._shape[1]]

    def pose(self, node: int) -> np.ndarray:
        return self._poses[node]

    # ------------------------------------------------------------------------------------- query
    def query(self, image: np.ndarray, pose=None, covariance=None, exclude_recent: int = 0) -> Match | None:
        """The best revisit among the stored places older than the ``exclude_recent`` most recent, or
        ``None``. Candidates: gated by pose uncertainty, then the ``n_candidates`` nearest by global
        descriptor; each gets the KLT test over circular shifts (paper: "rotated until the best match
        is found"); revisit when the degree of match (features tracked) >= ``min_tracked``."""
        cfg = self.config
        self.last_degrees = []
        exclude_recent = check.integer("exclude_recent", exclude_recent, 0)
        n = self._n - exclude_recent
        if n <= 0:
            return None
        grey, profile_fft, desc = self._prepare(image)
        m2 = self._gate(pose, covariance, n)
        idx = self._nearest_few(np.flatnonzero(m2 <= cfg.gate_chi2), desc, n)
        d2 = np.sum((self._desc.view[idx] - desc[None, :]) ** 2, axis=1)
        if np.isfinite(cfg.max_descriptor_distance):
            keep = d2 <= cfg.max_descriptor_distance**2
            idx, d2 = idx[keep], d2[keep]
        if idx.size == 0:
            return None
        # The n_candidates nearest, nearest first; at equal distances (a route driven again gives
        # identical images) the newest place first: a revisit then links to the last lap, not to
        # the first one every time, which would make the first lap's nodes hubs whose
        # elimination fills the pose graph's factorisation.
        order = np.lexsort((-idx, d2))[: cfg.n_candidates]
        best: Match | None = None
        w = self._shape[1]
        for node, dist2 in zip(idx[order], d2[order]):
            node = int(node)
            degree, shift, n_feat = self._klt_test(node, grey, profile_fft)
            self.last_degrees.append((node, degree, shift))
            if best is None or degree > best.degree:
                best = Match(
                    node, degree, shift, float(-2 * np.pi * shift / w), n_feat,
                    float(np.sqrt(dist2)), float(m2[node]),
                )
        if best is None or best.degree < cfg.min_tracked:
            return None
        return best

    def _nearest_few(self, idx: np.ndarray, desc: np.ndarray, n: int) -> np.ndarray:
        """The places of ``idx`` that can be among the ``n_candidates`` nearest to ``desc``.

        Past a few hundred places, the squared distances ``|a|^2 - 2 a.b + |b|^2`` over all ``n``
        stored rows take one matrix-vector product, where the exact ``sum((a - b)^2)`` of every
        gated row costs a copy and two passes of ``n x D`` values; the two differ by rounding
        only (at most a few ``D * eps`` times the squared norms), so every place within twice that
        of the ``n_candidates``-th smallest is kept, and the caller ranks those exactly: the same
        candidates as ranking all of ``idx`` exactly.
        """
        k = self.config.n_candidates
        if idx.size <= 4 * k + 256:
            return idx
        rows = self._desc.view[:n]
        b2 = float(desc @ desc)
        approx = (self._desc_norm2.view[:n] - 2.0 * (rows @ desc) + b2)[idx]
        kth = np.partition(approx, k - 1)[k - 1]
        margin = 64.0 * desc.size * np.finfo(np.float32).eps * (float(self._desc_norm2.view[idx].max()) + b2)
        return idx[approx <= kth + margin]

    def degree_of_match(self, node: int, image: np.ndarray) -> tuple[int, int]:
        """(features tracked, shift) of ``image`` against stored ``node``, with the rotation search."""
        grey, profile_fft, _ = self._prepare(image)
        degree, shift, _ = self._klt_test(node, grey, profile_fft)
        return degree, shift

    def _gate(self, pose, covariance, n: int) -> np.ndarray:
        """Squared Mahalanobis distance of the position difference with the summed covariances,
        vectorised over the first ``n`` stored places (0 where either pose is unknown)."""
        if pose is None or not np.isfinite(self.config.gate_chi2):
            return np.zeros(n)
        p = np.asarray(pose, dtype=float).ravel()[:2]
        s = self._cov.view[:n] + _position_cov(covariance)[None]
        dx = self._pos.view[:n] - p[None]
        unknown = ~np.isfinite(s).all(axis=(1, 2))
        s = np.where(unknown[:, None, None], np.eye(2), s)
        a, b, c, d = s[:, 0, 0], s[:, 0, 1], s[:, 1, 0], s[:, 1, 1]
        det = a * d - b * c
        with np.errstate(divide="ignore", invalid="ignore"):
            m2 = (d * dx[:, 0] ** 2 - (b + c) * dx[:, 0] * dx[:, 1] + a * dx[:, 1] ** 2) / det
        m2 = np.where(det > 0, m2, np.where(np.abs(dx).sum(axis=1) == 0, 0.0, np.inf))
        return np.where(unknown, 0.0, m2)

    def _klt_test(self, node: int, grey: np.ndarray, profile_fft: np.ndarray) -> tuple[int, int, int]:
        cfg = self.config
        w = self._shape[1]
        corners = self._corners[node]
        if len(corners) == 0:
            return 0, 0, 0
        shifts = self._coarse_shifts(self._profile_fft[node], profile_fft)
        tried: dict[int, tuple[int, float]] = {}
        for s in shifts:  # the next cross-correlation peak only when the previous one failed
            tried[s] = self._track(node, grey, s)
            if tried[s][0] >= cfg.min_tracked:
                break
        best_s = max(tried, key=lambda k: tried[k][0])
        if cfg.refine and 2 * tried[best_s][0] >= cfg.min_tracked:
            s2 = int((best_s + int(round(tried[best_s][1]))) % w)
            if s2 not in tried:
                tried[s2] = self._track(node, grey, s2)
            best_s = max(tried, key=lambda k: tried[k][0])
        shift = best_s if best_s <= w // 2 else best_s - w
        return tried[best_s][0], int(shift), len(corners)

    def _coarse_shifts(self, stored_fft: np.ndarray, query_fft: np.ndarray) -> list[int]:
        """Circular shifts s (query rolled by -s lines up with the stored image), best first, from
        the cross-correlation of the column profiles."""
        xc = np.fft.irfft(np.sum(query_fft * np.conj(stored_fft), axis=0), n=self._shape[1])
        k = self.config.n_shift_hypotheses
        order = np.argsort(-xc)
        picks: list[int] = []
        w = self._shape[1]
        for s in order:  # distinct peaks: skip neighbours of picks already made
            s = int(s)
            if all(min((s - p) % w, (p - s) % w) > 3 for p in picks):
                picks.append(s)
                if len(picks) == k:
                    break
        return picks

    def _track(self, node: int, grey: np.ndarray, shift: int) -> tuple[int, float]:
        """Track the stored corners of ``node`` into the query rolled by ``-shift`` columns, forward
        and backward; (number tracked, median horizontal flow of tracked features)."""
        cfg = self.config
        pad, w = self._pad, self._shape[1]
        raw = grey[:, pad : pad + w]
        target = _pad_columns(np.roll(raw, -shift, axis=1), pad)
        src = self._grey[node]
        p0 = self._corners[node]
        k = cfg.pretest_corners
        if 0 < k < len(p0):
            count, med = self._lk(src, target, p0[:k])
            if 2 * count * len(p0) < k * cfg.min_tracked:
                return count, med
        return self._lk(src, target, p0)

    def _lk(self, src: np.ndarray, target: np.ndarray, p0: np.ndarray) -> tuple[int, float]:
        cfg = self.config
        win = (cfg.lk_window, cfg.lk_window)
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(
            src, target, p0, None, winSize=win, maxLevel=cfg.lk_levels, criteria=self._lk_criteria
        )
        p2, st2, _ = cv2.calcOpticalFlowPyrLK(
            target, src, p1, None, winSize=win, maxLevel=cfg.lk_levels, criteria=self._lk_criteria
        )
        flow = (p1 - p0).reshape(-1, 2)
        fb = np.linalg.norm((p2 - p0).reshape(-1, 2), axis=1)
        good = (
            (st1.ravel() == 1)
            & (st2.ravel() == 1)
            & (fb <= cfg.fb_threshold)
            & (np.hypot(flow[:, 0], flow[:, 1]) <= cfg.max_flow)
            & (err1.ravel() <= cfg.max_lk_error)
        )
        count = int(np.count_nonzero(good))
        med = float(np.median(flow[good, 0])) if count else 0.0
        return count, med

    # ------------------------------------------------------------------------------ descriptors
    def _prepare(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        image = np.asarray(image)
        if image.ndim not in (2, 3) or image.dtype != np.uint8 or (image.ndim == 3 and image.shape[2] != 3):
            raise ValueError(f"image must be (H, W) or (H, W, 3) uint8, got {image.shape} {image.dtype}")
        shape = image.shape[:2]
        if self._shape is None:
            cfg = self.config
            if shape[0] < cfg.profile_bands or shape[1] < 8:
                raise ValueError(f"image shape {shape} too small for profile_bands={cfg.profile_bands}")
            self._shape = (int(shape[0]), int(shape[1]))
            self._pad = min(shape[1] // 2, cfg.lk_window * (2**cfg.lk_levels) + int(cfg.max_flow) + 2)
        elif shape != self._shape:
            raise ValueError(f"image shape {shape} differs from the stored places' {self._shape}")
        colour = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
        grey = cv2.cvtColor(colour, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        bands = self.config.profile_bands
        h, w = self._shape
        edges = np.linspace(0, h, bands + 1).astype(int)
        prof = np.add.reduceat(colour.astype(np.float32), edges[:-1], axis=0)
        prof /= np.diff(edges).astype(np.float32)[:, None, None]
        prof = prof.transpose(0, 2, 1).reshape(bands * 3, w) / 255.0  # (bands*3, W)
        prof -= prof.mean(axis=1, keepdims=True)
        profile_fft = np.fft.rfft(prof, axis=1)
        mags = np.abs(profile_fft[:, 1 : 1 + self.config.descriptor_harmonics]).ravel()
        norm = np.linalg.norm(mags)
        desc = (mags / norm if norm > 0 else mags).astype(np.float32)
        return _pad_columns(np.ascontiguousarray(grey), self._pad), profile_fft, desc


def _pad_columns(grey: np.ndarray, pad: int) -> np.ndarray:
    """Circular padding so features near the seam of the ring image can be tracked across it."""
    return np.ascontiguousarray(np.concatenate([grey[:, -pad:], grey, grey[:, :pad]], axis=1)) if pad else grey


def _position_cov(covariance) -> np.ndarray:
    if covariance is None:
        return np.diag([np.inf, np.inf])
    c = np.asarray(covariance, dtype=float)
    if c.ndim == 0:
        return np.eye(2) * float(c)
    if c.shape not in ((2, 2), (3, 3)):
        raise ValueError(f"covariance must be 2x2 or 3x3, got shape {c.shape}")
    return c[:2, :2]
