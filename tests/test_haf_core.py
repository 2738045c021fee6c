"""HAF core without ROS: height grid, integral image, features, F-score, SVM, weighting."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.haf_grasping.features import (HALF_WINDOW, WINDOW, FeatureEvaluator,
                                               FeatureSet, extract_windows, f_scores,
                                               generate_candidate_features,
                                               hand_designed_features,
                                               random_two_region_features, select_features,
                                               two_region_weights)
from bin_picking.haf_grasping.height_grid import (fill_unknown_cells, integral_image,
                                                  make_height_grid, region_sum)
from bin_picking.haf_grasping.planner import NEIGHBOUR_KERNEL, NEIGHBOUR_WEIGHT_SUM
from bin_picking.haf_grasping.svm import (HafModel, balanced_accuracy, fit_svm,
                                          model_from_sklearn, scaling_to_unit_range,
                                          sklearn_classifier)


def test_integral_image_region_sums_equal_brute_force():
    rng = np.random.default_rng(1)
    grid = rng.random((23, 31)).astype(np.float32)
    accumulated = integral_image(grid)
    assert accumulated.shape == (24, 32)
    for _ in range(500):
        i0, i1 = np.sort(rng.integers(0, 24, 2))
        j0, j1 = np.sort(rng.integers(0, 32, 2))
        expected = float(grid[i0:i1, j0:j1].astype(np.float64).sum())
        assert region_sum(accumulated, i0, j0, i1, j1) == pytest.approx(expected, abs=1e-9)
    # vectorised over many regions at once
    i0 = rng.integers(0, 10, 100)
    i1 = i0 + rng.integers(0, 13, 100)
    j0 = rng.integers(0, 15, 100)
    j1 = j0 + rng.integers(0, 16, 100)
    sums = region_sum(accumulated, i0, j0, i1, j1)
    brute = [grid[a:b, c:d].astype(np.float64).sum() for a, b, c, d in zip(i0, i1, j0, j1)]
    np.testing.assert_allclose(sums, brute, atol=1e-9)


def test_height_grid_takes_the_highest_point_and_keeps_unknown_cells_apart():
    points = np.array([[0.005, 0.005, 0.02], [0.006, 0.004, 0.05], [0.015, 0.005, 0.01],
                       [0.035, 0.005, -0.03]])
    grid = make_height_grid(points, (0.0, 0.0), 0.01, (4, 2), support_z=0.0, fill_radius=0)
    assert grid.raw[0, 0] == pytest.approx(0.05)
    assert grid.raw[1, 0] == pytest.approx(0.01)
    assert grid.raw[3, 0] == 0.0            # below the support: clipped to 0 but known
    assert np.isnan(grid.raw[2, 0]) and not grid.known[2, 0]
    assert grid.heights[2, 0] == 0.0        # unknown and not enclosed: the support


def test_unknown_cells_enclosed_by_an_object_keep_its_height():
    raw = np.full((9, 9), np.nan, dtype=np.float32)
    raw[2:7, 2:7] = 0.08                    # an object top seen from above
    raw[4, 3:6] = np.nan                    # a taped patch: no returns (paper Fig. 10)
    raw[0, :] = 0.0                         # floor seen in the first row
    raw[1, 2:7] = np.nan                    # shadow band between the floor and the object
    filled = fill_unknown_cells(raw, fill_radius=2)
    assert np.all(filled[4, 3:6] == pytest.approx(0.08))   # hole kept at the object's height
    assert np.all(filled[1, 2:7] == 0.0)                   # shadow: the lower bound, floor
    assert filled[8, 8] == 0.0                             # far from data: the support
    assert filled[5, 5] == pytest.approx(0.08)


def test_two_region_weights_follow_eq4():
    grid = np.zeros((WINDOW, WINDOW), dtype=np.float32)
    outer, inner = (3, 3, 11, 11), (5, 5, 9, 9)
    area_outer, area_inner = 64.0, 16.0
    w1, w2 = two_region_weights(area_outer, area_inner)
    regions = np.zeros((1, 4, 4), dtype=int)
    regions[0, 0], regions[0, 1] = outer, inner
    weights = np.zeros((1, 4))
    weights[0, :2] = w1, w2
    feature = FeatureSet(regions, weights, ['random2'])
    matrix = feature.window_matrix()
    flat = np.zeros((3, WINDOW * WINDOW))
    green_high = grid.copy()
    green_high[5:9, 5:9] = 0.1                         # inner (green) higher: good, f < 0
    red_high = grid.copy()
    red_high[3:11, 3:11] = 0.1
    red_high[5:9, 5:9] = 0.0                            # ring (red) higher: f > 0
    flat[0], flat[1], flat[2] = green_high.ravel(), red_high.ravel(), (grid + 0.05).ravel()
    values = flat @ matrix
    # hand computation: f = mean(ring) - mean(inner)
    assert values[0, 0] == pytest.approx(0.0 - 0.1)
    assert values[1, 0] == pytest.approx(0.1 - 0.0)
    assert values[2, 0] == pytest.approx(0.0, abs=1e-12)


def test_feature_values_on_a_hand_made_grid():
    # a 3-region feature: centre strip minus the mean of two finger strips
    regions = np.zeros((1, 4, 4), dtype=int)
    regions[0, :3] = [(5, 5, 9, 9), (5, 0, 9, 2), (5, 12, 9, 14)]
    weights = np.zeros((1, 4))
    weights[0, :3] = [2.0, -1.0, -0.5]
    features = FeatureSet(regions, weights, ['designed'])
    heights = np.zeros((20, 20), dtype=np.float32)
    heights[3:17, 3:17] = 0.01                        # a plateau of 1 cm
    heights[8:12, 8:12] = 0.05                        # the object in the middle
    heights[8:12, 3:5] = 0.02                         # something under the -y finger
    centre = (10, 10)                                 # window rows/cols 3 ... 16
    # region sums by hand: centre 16 cells x 0.05, left 8 cells x 0.02, right 8 x 0.01
    expected = 2.0 * 16 * 0.05 - 1.0 * 8 * 0.02 - 0.5 * 8 * 0.01
    evaluator = FeatureEvaluator(features)
    value = evaluator.evaluate_grid(heights, np.array([centre[0]]), np.array([centre[1]]))
    assert value[0, 0] == pytest.approx(expected, rel=1e-6)
    window = extract_windows(heights, np.array([centre[0]]), np.array([centre[1]]))
    assert window.shape == (1, WINDOW, WINDOW)
    assert (window.reshape(1, -1) @ features.window_matrix())[0, 0] == pytest.approx(expected)


def test_integral_image_features_equal_brute_force_for_generated_features():
    rng = np.random.default_rng(3)
    features = generate_candidate_features(seed=5, random_count=400, designed_count=200)
    assert (features.kinds == 'random2').sum() == 400
    assert (features.kinds == 'designed').sum() == 200
    heights = rng.random((40, 35)).astype(np.float32) * 0.1
    ci = rng.integers(HALF_WINDOW, 40 - HALF_WINDOW + 1, 50)
    cj = rng.integers(HALF_WINDOW, 35 - HALF_WINDOW + 1, 50)
    scale = rng.uniform(0.5, 2.0, len(features))
    offset = rng.uniform(-1, 1, len(features))
    fast = FeatureEvaluator(features, scale, offset).evaluate_grid(heights, ci, cj)
    brute = (extract_windows(heights, ci, cj).reshape(50, -1).astype(np.float64)
             @ features.window_matrix()) * scale + offset
    np.testing.assert_allclose(fast, brute, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match='outside the height grid'):
        FeatureEvaluator(features).evaluate_grid(heights, np.array([3]), np.array([10]))


def test_random_features_contain_the_centre_and_nest_the_second_region():
    features = random_two_region_features(np.random.default_rng(0), 2000)
    outer, inner = features.regions[:, 0], features.regions[:, 1]
    assert np.all((outer[:, 0] < HALF_WINDOW) & (outer[:, 2] > HALF_WINDOW))
    assert np.all((outer[:, 1] < HALF_WINDOW) & (outer[:, 3] > HALF_WINDOW))
    assert np.all((inner[:, 0] >= outer[:, 0]) & (inner[:, 2] <= outer[:, 2]))
    assert np.all((inner[:, 1] >= outer[:, 1]) & (inner[:, 3] <= outer[:, 3]))
    area = lambda r: (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])  # noqa: E731
    assert np.all(area(inner) < area(outer))
    assert len(np.unique(features.regions.reshape(2000, -1), axis=0)) == 2000
    designed = hand_designed_features(np.random.default_rng(0), 500)
    assert len(designed) == 500
    used = (designed.weights != 0).sum(axis=1)
    assert used.min() >= 2 and used.max() <= 4


def test_f_score_matches_the_formula_and_ranks_the_informative_feature_first():
    values = np.array([[1.0, 0.3], [2.0, 0.1], [3.0, 0.2], [7.0, 0.25], [8.0, 0.15],
                       [9.0, 0.2]])
    labels = np.array([0, 0, 0, 1, 1, 1])
    mean, mean_pos, mean_neg = 5.0, 8.0, 2.0
    expected = ((mean_pos - mean) ** 2 + (mean_neg - mean) ** 2) / (1.0 + 1.0)
    scores = f_scores(values, labels)
    assert scores[0] == pytest.approx(expected)
    assert scores[0] > scores[1]
    # selection on windows: a feature measuring the centre beats the corner ones
    rng = np.random.default_rng(2)
    windows = rng.random((400, WINDOW, WINDOW)).astype(np.float32) * 0.01
    labels = rng.integers(0, 2, 400)
    windows[labels == 1, 5:9, 5:9] += 0.05
    candidates = random_two_region_features(np.random.default_rng(4), 300)
    chosen, all_scores = select_features(windows, labels, candidates, count=10)
    assert len(chosen) == 10
    assert all_scores[chosen[0]] == pytest.approx(all_scores.max())


def _toy_problem(seed: int = 0, count: int = 600, dims: int = 12):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(count, dims))
    y = ((x[:, 0] ** 2 + x[:, 1] - 0.5 * x[:, 2]) > 0.8).astype(int)
    return x, y


def test_numpy_decision_function_equals_sklearn(tmp_path):
    x, y = _toy_problem()
    scale, offset = scaling_to_unit_range(x)
    inputs = x * scale + offset
    classifier = fit_svm(inputs, y, c_value=10.0, gamma=0.2)
    features = generate_candidate_features(0, 8, 4)        # 12 feature definitions
    model = model_from_sklearn(classifier, features, scale, offset, {'seed': 0})
    expected = classifier.decision_function(inputs)
    np.testing.assert_allclose(model.decision_function(inputs, dtype=np.float64), expected,
                               atol=1e-5, rtol=0)
    float32 = model.decision_function(inputs, dtype=np.float32)
    np.testing.assert_allclose(float32, expected, atol=1e-3, rtol=0)
    # stored without pickle, read back with allow_pickle=False
    path = tmp_path / 'model.npz'
    model.save(path)
    loaded = HafModel.load(path)
    assert loaded.metadata == {'seed': 0}
    np.testing.assert_allclose(loaded.decision_function(inputs, dtype=np.float64), expected,
                               atol=1e-5, rtol=0)
    # the same stored model as an sklearn SVC again
    rebuilt = sklearn_classifier(loaded)
    np.testing.assert_allclose(rebuilt.decision_function(inputs), expected, atol=1e-9)
    assert balanced_accuracy(y, expected > 0) > 0.9


def test_model_load_refuses_other_files(tmp_path):
    path = tmp_path / 'other.npz'
    np.savez(path, something=np.zeros(3))
    with pytest.raises(ValueError, match='cannot read HAF model'):
        HafModel.load(path)


def test_neighbour_weighting_is_table_one():
    assert NEIGHBOUR_KERNEL.shape == (9, 5)
    assert NEIGHBOUR_WEIGHT_SUM == 64.0
    assert NEIGHBOUR_KERNEL[4, 2] == 0.0                  # the hypothesis itself
    assert NEIGHBOUR_KERNEL[3, 2] == 4.0 and NEIGHBOUR_KERNEL[0, 2] == 1.0
    assert NEIGHBOUR_KERNEL[4, 0] == 3.0 and NEIGHBOUR_KERNEL[0, 0] == 0.0
