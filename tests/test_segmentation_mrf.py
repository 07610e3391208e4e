"""MRF of eq. (12)-(14) and its alpha-expansion solver (worker.vision.segmentation.mrf)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from worker.vision.segmentation.mrf import (
    alpha_expansion,
    binary_cut,
    expansion_move,
    grid_pairs,
    labelling_energy,
    node_index,
    pairwise_weights,
)
from worker.vision.segmentation.state import SegmentationError, SegmentationShapeError

#: Energies compared after float64 sums of a few hundred terms, nats.
ENERGY_ATOL = 1e-9
#: Seeds of the random MRF instances.
SEEDS = range(6)


def _random_problem(rng: np.random.Generator, shape: tuple[int, int], k: int, fill=1.0):
    """A random MRF on the pixels of a random mask of ``shape``: (unary, pairs, weights)."""
    mask = rng.random(shape) < fill
    mask[0, 0] = True
    pairs, distance = grid_pairs(mask)
    n = int(mask.sum())
    unary = rng.exponential(1.0, (n, k))
    weights = rng.exponential(0.6, pairs.shape[0]) / distance
    return unary, pairs, weights


def _brute_force(unary: np.ndarray, pairs: np.ndarray, weights: np.ndarray) -> float:
    """Minimum of eq. (12) over all K^N labellings (vectorised over labellings)."""
    n, k = unary.shape
    all_labels = np.array(list(itertools.product(range(k), repeat=n)))  # (K^N, N)
    data = unary[np.arange(n)[None], all_labels].sum(axis=1)
    cut = all_labels[:, pairs[:, 0]] != all_labels[:, pairs[:, 1]]
    return float((data + cut @ weights).min())


def test_grid_pairs_are_the_8_neighbours_once():
    mask = np.ones((3, 3), dtype=bool)
    pairs, distance = grid_pairs(mask)
    # 3x3 grid: 6 horizontal + 6 vertical + 4 + 4 diagonal pairs.
    assert pairs.shape == (20, 2)
    assert len({tuple(sorted(p)) for p in pairs.tolist()}) == 20
    assert np.count_nonzero(np.isclose(distance, np.sqrt(2))) == 8
    index = node_index(mask)
    assert index[1, 1] == 4
    centre_pairs = [p for p in pairs.tolist() if 4 in p]
    assert len(centre_pairs) == 8


def test_grid_pairs_skip_pixels_outside_the_mask():
    mask = np.array([[1, 0, 1], [0, 1, 0]], dtype=bool)
    pairs, distance = grid_pairs(mask)
    # Only diagonal contacts: (0,0)-(1,1) and (0,2)-(1,1).
    assert sorted(map(tuple, np.sort(pairs, axis=1).tolist())) == [(0, 2), (1, 2)]
    np.testing.assert_allclose(distance, np.sqrt(2))


def test_pairwise_weights_follow_eq_13_and_14():
    colors = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    pairs = np.array([[0, 1], [1, 2]])
    distance = np.array([1.0, np.sqrt(2)])
    weights, sigma = pairwise_weights(colors, pairs, distance, mu=2.0, kappa=0.5, sigma=10.0)
    assert sigma == 10.0
    np.testing.assert_allclose(weights[0], 2.0 * np.exp(-100.0 / 200.0) + 0.5)
    np.testing.assert_allclose(weights[1], (2.0 + 0.5) / np.sqrt(2))
    _, auto = pairwise_weights(colors, pairs, distance, mu=2.0, kappa=0.5)
    np.testing.assert_allclose(auto, np.sqrt(50.0))  # sqrt of the mean |dI|^2 (100, 0)


@pytest.mark.parametrize("seed", SEEDS)
def test_expansion_move_is_the_best_expansion(seed):
    """The graph cut of one move equals the best of all 2^N keep/switch choices."""
    rng = np.random.default_rng(seed)
    unary, pairs, weights = _random_problem(rng, (3, 3), 3)
    n = unary.shape[0]
    labels = rng.integers(0, 3, n)
    alpha = int(rng.integers(0, 3))
    moved = expansion_move(labels, alpha, unary, pairs, weights)
    assert np.all((moved == labels) | (moved == alpha))
    best = min(
        labelling_energy(np.where(np.array(switch, bool), alpha, labels), unary, pairs, weights)
        for switch in itertools.product((0, 1), repeat=n)
    )
    assert labelling_energy(moved, unary, pairs, weights) == pytest.approx(best, abs=ENERGY_ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_alpha_expansion_never_raises_the_energy(seed):
    rng = np.random.default_rng(seed)
    unary, pairs, weights = _random_problem(rng, (14, 12), 4, fill=0.8)
    start = rng.integers(0, 4, unary.shape[0])
    result = alpha_expansion(unary, pairs, weights, labels=start)
    energies = np.array(result.energies)
    assert energies[0] == pytest.approx(labelling_energy(start, unary, pairs, weights))
    assert np.all(np.diff(energies) <= ENERGY_ATOL)
    assert result.energy == pytest.approx(labelling_energy(result.labels, unary, pairs, weights))
    assert result.energy < energies[0]
    # A converged labelling admits no improving expansion.
    for alpha in range(4):
        moved = expansion_move(result.labels, alpha, unary, pairs, weights)
        assert labelling_energy(moved, unary, pairs, weights) >= result.energy - ENERGY_ATOL


@pytest.mark.parametrize("seed", SEEDS)
def test_two_labels_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    unary, pairs, weights = _random_problem(rng, (3, 4), 2)
    exact = _brute_force(unary, pairs, weights)
    result = alpha_expansion(unary, pairs, weights)
    assert result.energy == pytest.approx(exact, abs=ENERGY_ATOL)
    assert labelling_energy(binary_cut(unary, pairs, weights), unary, pairs, weights) == (
        pytest.approx(exact, abs=ENERGY_ATOL)
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_three_labels_match_brute_force_on_a_tiny_grid(seed):
    """On 3 x 3 grids alpha-expansion reaches the global minimum of all 3^9 labellings (it is
    guaranteed within a factor 2 of it for Potts terms, Boykov et al. 2001)."""
    rng = np.random.default_rng(seed)
    unary, pairs, weights = _random_problem(rng, (3, 3), 3)
    exact = _brute_force(unary, pairs, weights)
    result = alpha_expansion(unary, pairs, weights)
    assert result.energy <= 2.0 * exact + ENERGY_ATOL
    assert result.energy == pytest.approx(exact, abs=ENERGY_ATOL)


def test_alpha_expansion_rejects_bad_input():
    unary = np.zeros((4, 2))
    pairs = np.array([[0, 1]])
    with pytest.raises(SegmentationShapeError, match=r"expected shape \(1,\), got \(2,\)"):
        alpha_expansion(unary, pairs, np.ones(2))
    with pytest.raises(SegmentationError, match="finite"):
        alpha_expansion(np.full((4, 2), np.inf), pairs, np.ones(1))
    with pytest.raises(SegmentationError, match=">= 0"):
        alpha_expansion(unary, pairs, -np.ones(1))
    with pytest.raises(SegmentationError, match="node numbers"):
        alpha_expansion(unary, np.array([[0, 7]]), np.ones(1))
