"""The HAF grasp classifier: an RBF SVM trained with scikit-learn, stored without pickle and
evaluated by a vectorised numpy decision function.

Model file (.npz, read with ``allow_pickle=False``): the selected feature definitions
(regions, weights), the input scaling x = f * scale + offset (features to [-1, 1] on the
training data), the support vectors, their dual coefficients, the intercept, gamma and a JSON
metadata string (command, seed, data counts, validation scores).

Decision value d(x) = sum_k alpha_k exp(-gamma |x - s_k|^2) + b, positive = good grasp; it is
scikit-learn's ``SVC.decision_function`` for classes (0, 1).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from bin_picking.haf_grasping.features import FeatureEvaluator, FeatureSet

MODEL_FORMAT = 'haf_svm_v1'


@dataclass
class HafModel:
    """A trained HAF classifier (see the module docstring); arrays float64 as trained."""

    features: FeatureSet
    scale: np.ndarray            # (F,) feature scaling to [-1, 1]
    offset: np.ndarray           # (F,)
    support_vectors: np.ndarray  # (S, F)
    dual_coef: np.ndarray        # (S,) alpha_k * y_k
    intercept: float
    gamma: float
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.scale = np.asarray(self.scale, dtype=np.float64).reshape(-1)
        self.offset = np.asarray(self.offset, dtype=np.float64).reshape(-1)
        self.support_vectors = np.asarray(self.support_vectors, dtype=np.float64)
        self.dual_coef = np.asarray(self.dual_coef, dtype=np.float64).reshape(-1)
        count = len(self.features)
        if (self.scale.shape != (count,) or self.offset.shape != (count,)
                or self.support_vectors.ndim != 2 or self.support_vectors.shape[1] != count
                or self.dual_coef.shape != (len(self.support_vectors),)):
            raise ValueError('HAF model arrays have inconsistent shapes')
        self._cache: Dict[str, tuple] = {}

    # -- evaluation ---------------------------------------------------------------------------
    def scaled(self, raw_features: np.ndarray) -> np.ndarray:
        """Raw feature values (n, F) -> classifier inputs in about [-1, 1]."""
        return np.asarray(raw_features) * self.scale + self.offset

    def _vectors(self, dtype) -> tuple:
        key = np.dtype(dtype).name
        if key not in self._cache:
            vectors = self.support_vectors.astype(dtype)
            self._cache[key] = (vectors, np.einsum('ij,ij->i', vectors, vectors),
                                self.dual_coef.astype(dtype))
        return self._cache[key]

    def decision_function(self, inputs: np.ndarray, dtype=np.float32,
                          chunk: int = 4096) -> np.ndarray:
        """Decision values (n,) float64 of scaled inputs (n, F); > 0 means good grasp.

        Vectorised: squared distances by one matrix product per chunk (BLAS in ``dtype``),
        exp, and a matrix-vector product with the dual coefficients.
        """
        inputs = np.asarray(inputs)
        if inputs.ndim != 2 or inputs.shape[1] != len(self.features):
            raise ValueError(f'HAF model expects (n, {len(self.features)}) inputs, got '
                             f'{inputs.shape}')
        vectors, vector_norms, coefficients = self._vectors(dtype)
        out = np.empty(len(inputs), dtype=np.float64)
        gamma = np.asarray(self.gamma, dtype=dtype)
        for start in range(0, len(inputs), chunk):
            block = inputs[start:start + chunk].astype(dtype)
            distances = block @ vectors.T
            distances *= -2.0
            distances += np.einsum('ij,ij->i', block, block)[:, None]
            distances += vector_norms[None, :]
            np.maximum(distances, 0.0, out=distances)
            distances *= -gamma
            np.exp(distances, out=distances)
            out[start:start + len(block)] = distances @ coefficients
        return out + self.intercept

    def evaluator(self) -> FeatureEvaluator:
        """A FeatureEvaluator whose outputs are already scaled classifier inputs."""
        if 'evaluator' not in self._cache:
            self._cache['evaluator'] = (FeatureEvaluator(self.features, self.scale,
                                                         self.offset),)
        return self._cache['evaluator'][0]

    # -- storage ------------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write the model as an .npz of plain arrays (no pickled objects)."""
        arrays = {f'feature_{k}': v for k, v in self.features.to_arrays().items()}
        np.savez_compressed(
            path, format=np.array(MODEL_FORMAT), scale=self.scale, offset=self.offset,
            support_vectors=self.support_vectors, dual_coef=self.dual_coef,
            intercept=np.array(self.intercept), gamma=np.array(self.gamma),
            metadata=np.array(json.dumps(self.metadata, sort_keys=True)), **arrays)

    @classmethod
    def load(cls, path: Path) -> 'HafModel':
        """Read a model written by :meth:`save`; ValueError if the file is not one."""
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data['format']) != MODEL_FORMAT:
                    raise ValueError(f'{path} is not a {MODEL_FORMAT} model')
                features = FeatureSet(data['feature_regions'], data['feature_weights'],
                                      data['feature_kinds'])
                return cls(features=features, scale=data['scale'], offset=data['offset'],
                           support_vectors=data['support_vectors'],
                           dual_coef=data['dual_coef'], intercept=float(data['intercept']),
                           gamma=float(data['gamma']),
                           metadata=json.loads(str(data['metadata'])))
        except (KeyError, OSError) as error:
            raise ValueError(f'cannot read HAF model {path}: {error}') from error


def default_model_path() -> Path:
    """The model shipped in the package (haf_grasping/data/haf_model.npz), unless the
    environment variable BIN_PICKING_HAF_MODEL names another file."""
    override = os.environ.get('BIN_PICKING_HAF_MODEL')
    if override:
        return Path(override)
    return Path(__file__).resolve().parent / 'data' / 'haf_model.npz'


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def scaling_to_unit_range(values: np.ndarray) -> tuple:
    """(scale, offset) mapping each column's [min, max] of ``values`` onto [-1, 1]."""
    low, high = values.min(axis=0), values.max(axis=0)
    span = np.where(high - low > 1e-12, high - low, 1.0)
    scale = 2.0 / span
    return scale, -1.0 - low * scale


def balanced_accuracy(labels: np.ndarray, predicted: np.ndarray) -> float:
    """Mean of the true-positive and true-negative rates (labels and predictions 0/1)."""
    labels = np.asarray(labels).astype(bool)
    predicted = np.asarray(predicted).astype(bool)
    rates = []
    for value in (True, False):
        mask = labels == value
        if mask.any():
            rates.append(float(np.mean(predicted[mask] == value)))
    return float(np.mean(rates))


def cross_validate(inputs: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                   c_values: Sequence[float], gamma_values: Sequence[float], folds: int = 3,
                   max_samples: int = 6000, seed: int = 0, progress=None,
                   class_weight: Optional[str] = None) -> List[dict]:
    """Grid search of (C, gamma) by GroupKFold over scenes; balanced accuracy per pair.

    At most ``max_samples`` examples (drawn by whole scenes) are used to keep it fast.
    ``class_weight`` is scikit-learn's (None or 'balanced': C scaled per class inversely
    to its frequency).
    """
    from sklearn.model_selection import GroupKFold
    from sklearn.svm import SVC
    rng = np.random.default_rng(seed)
    scenes = np.unique(groups)
    rng.shuffle(scenes)
    keep, total = [], 0
    for scene in scenes:
        members = np.nonzero(groups == scene)[0]
        keep.append(members)
        total += len(members)
        if total >= max_samples:
            break
    keep = np.concatenate(keep)
    x, y, g = inputs[keep], labels[keep], groups[keep]
    results = []
    splitter = GroupKFold(n_splits=folds)
    for c_value in c_values:
        for gamma in gamma_values:
            scores, vectors = [], []
            started = time.perf_counter()
            for train, test in splitter.split(x, y, g):
                classifier = SVC(C=c_value, kernel='rbf', gamma=gamma, cache_size=1000,
                                 class_weight=class_weight)
                classifier.fit(x[train], y[train])
                scores.append(balanced_accuracy(y[test], classifier.predict(x[test])))
                vectors.append(len(classifier.support_))
            results.append({'C': float(c_value), 'gamma': float(gamma),
                            'balanced_accuracy': float(np.mean(scores)),
                            'fold_scores': [float(s) for s in scores],
                            'support_vectors': int(np.mean(vectors)),
                            'samples': int(len(keep)),
                            'seconds': round(time.perf_counter() - started, 2)})
            if progress is not None:
                progress(1)
    return results


def fit_svm(inputs: np.ndarray, labels: np.ndarray, c_value: float, gamma: float,
            class_weight: Optional[str] = None):
    """A scikit-learn SVC (RBF) fitted on scaled inputs and 0/1 labels (``class_weight``
    None or 'balanced', as scikit-learn)."""
    from sklearn.svm import SVC
    classifier = SVC(C=c_value, kernel='rbf', gamma=gamma, cache_size=2000,
                     class_weight=class_weight)
    classifier.fit(inputs, labels)
    return classifier


def model_from_sklearn(classifier, features: FeatureSet, scale: np.ndarray,
                       offset: np.ndarray, metadata: Optional[dict] = None) -> HafModel:
    """HafModel holding a fitted binary ``SVC``'s support vectors and coefficients."""
    if list(classifier.classes_) != [0, 1]:
        raise ValueError(f'expected classes [0, 1], got {list(classifier.classes_)}')
    return HafModel(features=features, scale=scale, offset=offset,
                    support_vectors=classifier.support_vectors_,
                    dual_coef=classifier.dual_coef_[0], intercept=float(classifier.intercept_[0]),
                    gamma=float(classifier._gamma), metadata=dict(metadata or {}))


def sklearn_classifier(model: HafModel):
    """The same model as a scikit-learn ``SVC`` (for benchmarks and tests): its
    ``decision_function`` uses libsvm on our stored support vectors and coefficients."""
    from sklearn.svm import SVC
    classifier = SVC(C=1.0, kernel='rbf', gamma=model.gamma)
    negatives = int((model.dual_coef < 0).sum())
    order = np.argsort(model.dual_coef > 0, kind='stable')  # class 0 first, as libsvm stores
    vectors = np.ascontiguousarray(model.support_vectors[order])
    dual = model.dual_coef[order][None, :]
    classifier.support_vectors_ = vectors
    classifier.dual_coef_ = dual
    classifier._dual_coef_ = -dual
    classifier.intercept_ = np.array([model.intercept])
    classifier._intercept_ = -classifier.intercept_
    classifier.support_ = np.arange(len(vectors), dtype=np.int32)
    classifier._n_support = np.array([negatives, len(vectors) - negatives], dtype=np.int32)
    classifier.classes_ = np.array([0, 1])
    classifier._gamma = model.gamma
    classifier.shape_fit_ = (len(vectors), vectors.shape[1])
    classifier._probA = np.zeros(0)
    classifier._probB = np.zeros(0)
    classifier.fit_status_ = 0
    classifier._sparse = False
    classifier.n_features_in_ = vectors.shape[1]
    classifier.class_weight_ = np.ones(2)
    classifier._effective_probability = False
    return classifier
