"""Height Accumulated Features (HAF, eq. 1-3 of "Empty the Basket"): definitions, generation,
evaluation through integral images, and F-score selection. Pure numpy.

A feature is 2-4 weighted rectangular regions of a square window of ``WINDOW`` x ``WINDOW``
cells (14 x 14 in the paper) centred on a grid *vertex*, the candidate grasp centre: cells
[c - 7, c + 7) along each axis. Its value is f = sum_i w_i * r_i, r_i the sum of the heights
(m) in region i (eq. 1-2). Window axes: a (rows) along the grid frame's x, the direction of
the finger width; b (columns) along y, the hand's closing direction. The window is scaled to
the hand: it spans 1.4 times the hand opening, so the open fingers sit at about
b = 1.5 ... 2 and b = 12 ... 12.5 (see ``planner``).

Regions are stored as (i0, j0, i1, j1), half-open, window coordinates; unused regions of a
feature have zero weight and zero size.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from bin_picking.haf_grasping.height_grid import integral_image

WINDOW = 14
HALF_WINDOW = WINDOW // 2
MAX_REGIONS = 4


@dataclass
class FeatureSet:
    """HA-Feature definitions: regions (F, 4, 4) int (i0, j0, i1, j1), weights (F, 4)."""

    regions: np.ndarray
    weights: np.ndarray
    kinds: np.ndarray  # (F,) str: 'random2' or 'designed'

    def __post_init__(self) -> None:
        self.regions = np.asarray(self.regions, dtype=np.int16).reshape(-1, MAX_REGIONS, 4)
        self.weights = np.asarray(self.weights, dtype=np.float64).reshape(-1, MAX_REGIONS)
        self.kinds = np.asarray(self.kinds, dtype='<U8').reshape(-1)
        if not (len(self.regions) == len(self.weights) == len(self.kinds)):
            raise ValueError('feature regions, weights and kinds differ in length')
        i0, j0, i1, j1 = (self.regions[..., k] for k in range(4))
        used = self.weights != 0
        if np.any(used & ((i0 < 0) | (j0 < 0) | (i1 > WINDOW) | (j1 > WINDOW)
                          | (i1 <= i0) | (j1 <= j0))):
            raise ValueError(f'feature regions must be non-empty and inside the '
                             f'{WINDOW} x {WINDOW} window')

    def __len__(self) -> int:
        return len(self.weights)

    def subset(self, indices: np.ndarray) -> 'FeatureSet':
        """The features at ``indices`` (in that order)."""
        indices = np.asarray(indices, dtype=np.int64)
        return FeatureSet(self.regions[indices], self.weights[indices], self.kinds[indices])

    def window_matrix(self) -> np.ndarray:
        """(WINDOW * WINDOW, F) float64 M with features = windows.reshape(n, -1) @ M.

        Brute force (no integral image): each cell carries the summed weight of the regions
        that contain it. Used for training on stored windows and as a cross-check.
        """
        matrix = np.zeros((WINDOW, WINDOW, len(self)), dtype=np.float64)
        for f in range(len(self)):
            for k in range(MAX_REGIONS):
                weight = self.weights[f, k]
                if weight != 0:
                    i0, j0, i1, j1 = self.regions[f, k]
                    matrix[i0:i1, j0:j1, f] += weight
        return matrix.reshape(WINDOW * WINDOW, len(self))

    def to_arrays(self) -> Dict[str, np.ndarray]:
        """Arrays for np.savez (no pickled objects)."""
        return {'regions': self.regions, 'weights': self.weights, 'kinds': self.kinds}

    @classmethod
    def from_arrays(cls, arrays) -> 'FeatureSet':
        """Inverse of :meth:`to_arrays` (``arrays`` may be an open npz file)."""
        return cls(np.asarray(arrays['regions']), np.asarray(arrays['weights']),
                   np.asarray(arrays['kinds']))


class FeatureEvaluator:
    """Evaluates a FeatureSet at many window centres of a height grid via its integral image.

    The distinct rectangles of all features are summed once per centre (four look-ups each);
    feature values are then one matrix product: sums (n, U) @ weights (U, F).
    ``scale``/``offset`` (F,) map raw values to the classifier's input: x = f * scale + offset.
    """

    def __init__(self, features: FeatureSet, scale: Optional[np.ndarray] = None,
                 offset: Optional[np.ndarray] = None):
        used = features.weights != 0
        rects = features.regions[used]
        unique, inverse = np.unique(rects.reshape(-1, 4), axis=0, return_inverse=True)
        self.rectangles = unique.astype(np.int64)          # (U, 4) window coordinates
        combination = np.zeros((len(unique), len(features)), dtype=np.float64)
        feature_index = np.nonzero(used)[0]
        np.add.at(combination, (inverse.reshape(-1), feature_index), features.weights[used])
        if scale is not None:
            combination = combination * np.asarray(scale, dtype=np.float64)[None, :]
        self.combination = combination.astype(np.float32)
        self.offset = (np.zeros(len(features), np.float32) if offset is None
                       else np.asarray(offset, dtype=np.float32))
        self.feature_count = len(features)

    def evaluate(self, accumulated: np.ndarray, centres_i: np.ndarray,
                 centres_j: np.ndarray) -> np.ndarray:
        """(n, F) float32 feature values at grid vertices (``centres_i``, ``centres_j``).

        ``accumulated``: integral image (nx + 1, ny + 1) of the height grid. Every centre must
        have its whole window inside the grid: HALF_WINDOW <= c <= n - HALF_WINDOW.
        """
        centres_i = np.asarray(centres_i, dtype=np.int64)
        centres_j = np.asarray(centres_j, dtype=np.int64)
        nx, ny = accumulated.shape[0] - 1, accumulated.shape[1] - 1
        if len(centres_i) and (centres_i.min() < HALF_WINDOW or centres_j.min() < HALF_WINDOW
                               or centres_i.max() > nx - HALF_WINDOW
                               or centres_j.max() > ny - HALF_WINDOW):
            raise ValueError('a feature window reaches outside the height grid')
        stride = accumulated.shape[1]
        flat = np.ascontiguousarray(accumulated, dtype=np.float32).ravel()
        corners = self._corner_offsets(stride)
        base = ((centres_i - HALF_WINDOW) * stride + (centres_j - HALF_WINDOW)).astype(
            np.int32)[:, None]
        # AH(i1, j1) - AH(i0, j1) - AH(i1, j0) + AH(i0, j0): four look-ups per region
        sums = flat[base + corners[0]]
        sums -= flat[base + corners[1]]
        sums -= flat[base + corners[2]]
        sums += flat[base + corners[3]]
        return sums @ self.combination + self.offset

    def _corner_offsets(self, stride: int) -> np.ndarray:
        """(4, U) int32 flat offsets of the corners (i1, j1), (i0, j1), (i1, j0), (i0, j0) of
        every rectangle in an integral image with rows of ``stride`` values."""
        if getattr(self, '_corner_stride', None) != stride:
            i0, j0, i1, j1 = (self.rectangles[:, k] for k in range(4))
            self._corners = np.stack([i1 * stride + j1, i0 * stride + j1, i1 * stride + j0,
                                      i0 * stride + j0]).astype(np.int32)[:, None, :]
            self._corner_stride = stride
        return self._corners

    def evaluate_grid(self, heights: np.ndarray, centres_i: np.ndarray,
                      centres_j: np.ndarray) -> np.ndarray:
        """Like :meth:`evaluate`, from the height grid itself (builds the integral image)."""
        return self.evaluate(integral_image(heights), centres_i, centres_j)


def extract_windows(heights: np.ndarray, centres_i: np.ndarray,
                    centres_j: np.ndarray) -> np.ndarray:
    """(n, WINDOW, WINDOW) copies of the height windows centred on grid vertices."""
    centres_i = np.asarray(centres_i, dtype=np.int64)
    centres_j = np.asarray(centres_j, dtype=np.int64)
    offsets = np.arange(WINDOW) - HALF_WINDOW
    rows = centres_i[:, None, None] + offsets[None, :, None]
    cols = centres_j[:, None, None] + offsets[None, None, :]
    return np.asarray(heights)[rows, cols]


# ---------------------------------------------------------------------------------------------
# generation
# ---------------------------------------------------------------------------------------------
def two_region_weights(area_outer: np.ndarray,
                       area_inner: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Weights (w1, w2) of a 2-region feature (R2 inside R1) with f = mean(R1 \\ R2) -
    mean(R2): f < 0 when the inner (green) region is higher on average (eq. 4)."""
    ring = area_outer - area_inner
    return 1.0 / ring, -(1.0 / ring + 1.0 / area_inner)


def random_two_region_features(rng: np.random.Generator, count: int = 35000) -> FeatureSet:
    """``count`` distinct random 2-region features: R1 contains the window centre, R2 is a
    smaller rectangle inside R1, weights from :func:`two_region_weights`."""
    chosen = {}
    while len(chosen) < count:
        batch = 4 * (count - len(chosen)) + 64
        i0 = rng.integers(0, HALF_WINDOW, batch)
        i1 = rng.integers(HALF_WINDOW + 1, WINDOW + 1, batch)
        j0 = rng.integers(0, HALF_WINDOW, batch)
        j1 = rng.integers(HALF_WINDOW + 1, WINDOW + 1, batch)
        a0 = i0 + np.floor(rng.random(batch) * (i1 - i0)).astype(int)
        a1 = a0 + 1 + np.floor(rng.random(batch) * (i1 - a0)).astype(int)
        b0 = j0 + np.floor(rng.random(batch) * (j1 - j0)).astype(int)
        b1 = b0 + 1 + np.floor(rng.random(batch) * (j1 - b0)).astype(int)
        for row in zip(i0, j0, i1, j1, a0, b0, a1, b1):
            if (row[4] - row[0] + row[2] - row[6] + row[5] - row[1] + row[3] - row[7]) == 0:
                continue  # R2 == R1
            key = tuple(int(v) for v in row)
            chosen.setdefault(key, None)
            if len(chosen) == count:
                break
    rects = np.array(list(chosen), dtype=np.int64)
    outer = rects[:, :4]
    inner = rects[:, 4:]
    area_outer = (outer[:, 2] - outer[:, 0]) * (outer[:, 3] - outer[:, 1])
    area_inner = (inner[:, 2] - inner[:, 0]) * (inner[:, 3] - inner[:, 1])
    w1, w2 = two_region_weights(area_outer.astype(float), area_inner.astype(float))
    regions = np.zeros((count, MAX_REGIONS, 4), dtype=np.int64)
    regions[:, 0], regions[:, 1] = outer, inner
    weights = np.zeros((count, MAX_REGIONS))
    weights[:, 0], weights[:, 1] = w1, w2
    return FeatureSet(regions, weights, np.full(count, 'random2'))


def _area(rect) -> int:
    return (rect[2] - rect[0]) * (rect[3] - rect[1])


def hand_designed_features(rng: np.random.Generator, count: int = 600,
                           perturbation: float = 0.25) -> FeatureSet:
    """``count`` distinct hand-designed 2-4 region features with perturbed weights.

    Families (a along the finger width, b along the closing direction; centre strip C =
    [a0, a1) x [7 - c, 7 + c), finger strips L/R = [a0, a1) x [l0, l1) and its mirror):
      mean(C) - (mean(L) + mean(R)) / 2                 3 regions: object between free fingers
      the same minus k * mean(window)                   4 regions: relative to the surroundings
      mean(C) - mean(L) or mean(C) - mean(R)            2 regions: one finger at a time
      C, L, R and the strip E beyond C along a          4 regions: centred along the object
      mean(band around C) - mean(C), band inside window 2 regions, overlapping
    Each weight is multiplied by a factor drawn from [1 - perturbation, 1 + perturbation].
    """
    half_lengths = (1, 2, 3, 4, 5, 7)
    centre_halves = (1, 2, 3, 4)
    finger_strips = ((0, 1), (0, 2), (1, 2), (1, 3), (0, 3), (2, 3), (2, 4))
    chosen: Dict[tuple, Tuple[np.ndarray, np.ndarray]] = {}
    attempts = 0
    while len(chosen) < count and attempts < 100 * count:
        attempts += 1
        half = half_lengths[rng.integers(len(half_lengths))]
        c = centre_halves[rng.integers(len(centre_halves))]
        l0, l1 = finger_strips[rng.integers(len(finger_strips))]
        if l1 > HALF_WINDOW - c:
            continue
        a0, a1 = HALF_WINDOW - half, HALF_WINDOW + half
        centre = (a0, HALF_WINDOW - c, a1, HALF_WINDOW + c)
        left = (a0, l0, a1, l1)
        right = (a0, WINDOW - l1, a1, WINDOW - l0)
        family = int(rng.integers(5))
        if family == 0:
            rects = [centre, left, right]
            base = [1 / _area(centre), -0.5 / _area(left), -0.5 / _area(right)]
        elif family == 1:
            whole = (0, 0, WINDOW, WINDOW)
            k = rng.uniform(0.2, 0.6)
            rects = [centre, left, right, whole]
            base = [1 / _area(centre), -0.5 / _area(left), -0.5 / _area(right),
                    -k / _area(whole)]
        elif family == 2:
            side = left if rng.random() < 0.5 else right
            rects = [centre, side]
            base = [1 / _area(centre), -1 / _area(side)]
        elif family == 3:
            extent = int(rng.integers(1, 4))
            if rng.random() < 0.5:
                beyond = (a1, HALF_WINDOW - c, min(WINDOW, a1 + extent), HALF_WINDOW + c)
            else:
                beyond = (max(0, a0 - extent), HALF_WINDOW - c, a0, HALF_WINDOW + c)
            if _area(beyond) <= 0:
                continue
            rects = [centre, left, right, beyond]
            base = [1 / _area(centre), -0.5 / _area(left), -0.5 / _area(right),
                    -0.3 / _area(beyond)]
        else:
            band = (max(0, a0 - 1), l0, min(WINDOW, a1 + 1), WINDOW - l0)
            ring = _area(band) - _area(centre)
            if ring <= 0:
                continue
            w1, w2 = two_region_weights(float(_area(band)), float(_area(centre)))
            rects = [band, centre]
            base = [w1, w2]
        factors = rng.uniform(1 - perturbation, 1 + perturbation, len(base))
        weights = np.zeros(MAX_REGIONS)
        weights[:len(base)] = np.asarray(base) * factors
        regions = np.zeros((MAX_REGIONS, 4), dtype=np.int64)
        regions[:len(rects)] = rects
        # up to three differently perturbed copies of the same regions
        key = tuple(int(v) for v in regions.ravel()) + (family, int(rng.integers(3)))
        if key not in chosen:
            chosen[key] = (regions, weights)
    regions = np.stack([r for r, _ in chosen.values()])
    weights = np.stack([w for _, w in chosen.values()])
    return FeatureSet(regions, weights, np.full(len(weights), 'designed'))


def generate_candidate_features(seed: int, random_count: int = 35000,
                                designed_count: int = 600) -> FeatureSet:
    """The full candidate pool: random 2-region features followed by hand-designed ones."""
    rng = np.random.default_rng(seed)
    random_set = random_two_region_features(rng, random_count)
    designed = hand_designed_features(rng, designed_count)
    return FeatureSet(np.concatenate([random_set.regions, designed.regions]),
                      np.concatenate([random_set.weights, designed.weights]),
                      np.concatenate([random_set.kinds, designed.kinds]))


# ---------------------------------------------------------------------------------------------
# F-score selection (Chen and Lin, "Combining SVMs with various feature selection strategies")
# ---------------------------------------------------------------------------------------------
def f_scores(values: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """F-score of every column of ``values`` (n, F) for binary ``labels`` (n,) in {0, 1}.

    F = ((mean+ - mean)^2 + (mean- - mean)^2) / (var+ + var-), unbiased class variances;
    0 where both classes are constant.
    """
    values = np.asarray(values, dtype=np.float64)
    labels = np.asarray(labels).astype(bool)
    positive, negative = values[labels], values[~labels]
    if len(positive) < 2 or len(negative) < 2:
        raise ValueError('F-score needs at least two examples of each class')
    mean = values.mean(axis=0)
    mean_pos, mean_neg = positive.mean(axis=0), negative.mean(axis=0)
    numerator = (mean_pos - mean) ** 2 + (mean_neg - mean) ** 2
    denominator = positive.var(axis=0, ddof=1) + negative.var(axis=0, ddof=1)
    scores = np.zeros_like(numerator)
    nonzero = denominator > 1e-18
    scores[nonzero] = numerator[nonzero] / denominator[nonzero]
    return scores


def select_features(windows: np.ndarray, labels: np.ndarray, candidates: FeatureSet,
                    count: int = 300, max_correlation: float = 0.98, chunk: int = 2048,
                    progress=None) -> Tuple[np.ndarray, np.ndarray]:
    """Indices of ``count`` candidate features chosen by F-score, and all F-scores.

    ``windows``: (n, WINDOW, WINDOW) training height windows (m); ``labels`` (n,) 0/1.
    Features are ranked by F-score; a feature whose correlation with an already chosen one
    exceeds ``max_correlation`` (on a subsample) is skipped, so the 300 are not copies of
    each other. ``progress``: optional callable(int) advanced per chunk of features.
    """
    flat = np.asarray(windows, dtype=np.float32).reshape(len(windows), -1)
    scores = np.empty(len(candidates))
    for start in range(0, len(candidates), chunk):
        part = candidates.subset(np.arange(start, min(start + chunk, len(candidates))))
        values = flat @ part.window_matrix().astype(np.float32)
        scores[start:start + len(part)] = f_scores(values, labels)
        if progress is not None:
            progress(len(part))
    order = np.argsort(-scores, kind='stable')
    rng = np.random.default_rng(0)
    sample = flat[rng.choice(len(flat), size=min(len(flat), 4000), replace=False)]
    chosen, chosen_values = [], []
    for index in order:
        values = sample @ candidates.subset([index]).window_matrix()[:, 0]
        values = values - values.mean()
        norm = np.linalg.norm(values)
        if norm < 1e-12:
            continue
        values = values / norm
        if chosen_values and np.max(np.abs(np.stack(chosen_values) @ values)) > max_correlation:
            continue
        chosen.append(int(index))
        chosen_values.append(values)
        if len(chosen) == count:
            break
    return np.asarray(chosen, dtype=np.int64), scores
