"""The MRF of paper eq. (12)-(14) over the foreground pixels and its alpha-expansion solver.

Energy of a labelling L of N nodes (the foreground pixels) with labels 0..K-1:

    Psi(L) = sum_i U_i(l_i) + sum_{(i,j) in E} w_ij [l_i != l_j]                    (eq. (12))

U the unary potential (-log of eq. (17), built by ``segment.py``), E the 8-connected pixel
pairs, each counted once, with the weight of a differing pair

    w_ij = mu / S(i,j) exp(-|I_i - I_j|^2 / (2 sigma^2))        contrast term, eq. (13)
         + kappa / S(i,j)                                        generalised Potts, eq. (14)

S(i,j) the distance of the pixel centres (1 or sqrt 2): the paper's kappa_ij is taken as
kappa / S(i,j) so that the Potts term, like the contrast term, measures boundary length on the
8-grid (Boykov & Jolly 2001). Eq. (12) sums over the neighbours of every pixel, i.e. each pair
twice; counting each pair once only halves mu and kappa. sigma defaults to the GrabCut choice
2 sigma^2 = 2 <|I_i - I_j|^2> over the view's pairs (Rother et al. 2004).

Alpha-expansion (Boykov, Veksler & Zabih 2001, [58]): for every label alpha in turn one binary
graph cut decides for every node "keep its label" (x = 0) or "switch to alpha" (x = 1). A pair
costs A = w[l_i != l_j] (both keep), B = w[l_i != alpha] (i keeps, j switches),
C = w[alpha != l_j], D = 0, and with Potts weights B + C >= A + D, so each move is
graph-representable (Kolmogorov & Zabih 2004):

    E(x_i, x_j) = A + (C - A) x_i + (D - C) x_j + (B + C - A - D) (1 - x_i) x_j,

one directed edge i -> j of capacity B + C - A - D (cut when i stays with the source, x_i = 0,
and j goes to the sink, x_j = 1) plus terminal edges for the linear terms. A move is kept only
if it lowers the energy; cycles over all labels stop when none does (or after ``max_cycles``).
The cuts are PyMaxflow's (Boykov-Kolmogorov maxflow), one graph per move with per-edge
capacities (a grid solver with one label-cost matrix cannot take the per-pair weights).
With two labels the problem is binary and submodular: one cut over all nodes (label 0 at the
source side, label 1 at the sink side) gives its global optimum (Greig, Porteous & Seheult
1989), which ``alpha_expansion`` then returns instead of expansion moves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import maxflow
import numpy as np

from worker.vision.segmentation.state import SegmentationError, expect_shape

#: Neighbour offsets (dy, dx) of the 8-connected grid, each unordered pair once.
NEIGHBOUR_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))

#: A move must lower the energy by more than this (relative to |energy|) to be kept.
RELATIVE_ENERGY_TOLERANCE = 1e-12


def node_index(mask: np.ndarray) -> np.ndarray:
    """(H, W) int64: node number of every mask pixel (row-major order), -1 elsewhere."""
    mask = np.asarray(mask, dtype=bool)
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[mask] = np.arange(int(mask.sum()))
    return index


def grid_pairs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 8-connected pixel pairs inside ``mask`` (H, W) bool, each once.

    Returns (pairs (E, 2) int64 node numbers of ``node_index(mask)``, distance (E,) float64,
    pixels: S(i, j) of eq. (13)).
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise expect_shape("grid_pairs mask", mask.shape, "(H, W)")
    index = node_index(mask)
    h, w = mask.shape
    pairs, dist = [], []
    for dy, dx in NEIGHBOUR_OFFSETS:
        ys, ye = 0, h - dy
        xs, xe = max(0, -dx), w - max(0, dx)
        a = index[ys:ye, xs:xe]
        b = index[ys + dy : ye + dy, xs + dx : xe + dx]
        both = (a >= 0) & (b >= 0)
        pairs.append(np.stack([a[both], b[both]], axis=1))
        dist.append(np.full(int(both.sum()), float(np.hypot(dy, dx))))
    return np.concatenate(pairs).astype(np.int64), np.concatenate(dist)


def pairwise_weights(
    colors: np.ndarray,
    pairs: np.ndarray,
    distance: np.ndarray,
    mu: float,
    kappa: float,
    sigma: float | None = None,
) -> tuple[np.ndarray, float]:
    """w_ij of eq. (13) + (14) for every pair (module doc).

    colors: (N, 3) float64 RGB grey levels of the nodes. pairs: (E, 2) node numbers.
    distance: (E,) pixel distances S(i, j). mu, kappa: nats at unit distance. sigma: grey
    levels, or None for sqrt(<|I_i - I_j|^2>) over the pairs.
    Returns (weights (E,) float64 nats, the sigma used).
    """
    colors = np.asarray(colors, dtype=np.float64)
    diff2 = np.sum((colors[pairs[:, 0]] - colors[pairs[:, 1]]) ** 2, axis=1)
    if sigma is None:
        mean = float(diff2.mean()) if diff2.size else 0.0
        sigma = float(np.sqrt(mean)) if mean > 0 else 1.0
    contrast = mu * np.exp(-diff2 / (2.0 * sigma**2))
    return (contrast + kappa) / distance, sigma


def labelling_energy(
    labels: np.ndarray, unary: np.ndarray, pairs: np.ndarray, weights: np.ndarray
) -> float:
    """Psi(L) of eq. (12): sum_i U_i(l_i) + sum_pairs w_ij [l_i != l_j].

    labels: (N,) int label per node. unary: (N, K) float64. pairs: (E, 2). weights: (E,).
    """
    labels = np.asarray(labels, dtype=np.int64)
    data = float(unary[np.arange(labels.shape[0]), labels].sum())
    cut = labels[pairs[:, 0]] != labels[pairs[:, 1]]
    return data + float(weights[cut].sum())


@dataclass
class ExpansionResult:
    """Outcome of alpha-expansion.

    labels: (N,) int64 final labels. energy: Psi of the final labelling (eq. (12)), nats.
    energies: Psi after the initial labelling and after every kept move, non-increasing.
    moves: number of graph cuts solved. cycles: label cycles run.
    """

    labels: np.ndarray
    energy: float
    energies: list[float] = field(default_factory=list)
    moves: int = 0
    cycles: int = 0


def expansion_move(
    labels: np.ndarray, alpha: int, unary: np.ndarray, pairs: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """The optimal alpha-expansion of ``labels``: (N,) int64 new labels (module doc)."""
    n = labels.shape[0]
    keep_cost = unary[np.arange(n), labels]
    switch_cost = unary[:, alpha].copy()
    li, lj = labels[pairs[:, 0]], labels[pairs[:, 1]]
    a = weights * (li != lj)
    b = weights * (li != alpha)
    c = weights * (lj != alpha)
    # E = A + (C - A) x_i + (0 - C) x_j + (B + C - A) (1 - x_i) x_j
    linear = np.zeros(n)
    np.add.at(linear, pairs[:, 0], c - a)
    np.add.at(linear, pairs[:, 1], -c)
    linear += switch_cost - keep_cost  # cost of x = 1 relative to x = 0
    capacity = b + c - a
    graph = maxflow.Graph[float](n, pairs.shape[0])
    nodes = graph.add_nodes(n)
    # Terminal edges: source capacity is paid when x = 1 (node on the sink side).
    graph.add_grid_tedges(nodes, np.maximum(linear, 0.0), np.maximum(-linear, 0.0))
    edges = capacity > 0
    if np.any(edges):
        graph.add_edges(
            nodes[pairs[edges, 0]],
            nodes[pairs[edges, 1]],
            capacity[edges],
            np.zeros(int(edges.sum())),
        )
    graph.maxflow()
    switch = graph.get_grid_segments(nodes)  # True: sink side, x = 1
    return np.where(switch, alpha, labels)


def binary_cut(unary: np.ndarray, pairs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Global minimum of eq. (12) with two labels: (N,) int64 labels in {0, 1}.

    A differing pair costs w_ij either way: an edge of capacity w_ij in both directions.
    """
    n = unary.shape[0]
    linear = unary[:, 1] - unary[:, 0]  # cost of label 1 relative to label 0
    graph = maxflow.Graph[float](n, pairs.shape[0])
    nodes = graph.add_nodes(n)
    graph.add_grid_tedges(nodes, np.maximum(linear, 0.0), np.maximum(-linear, 0.0))
    if pairs.shape[0]:
        graph.add_edges(nodes[pairs[:, 0]], nodes[pairs[:, 1]], weights, weights)
    graph.maxflow()
    return graph.get_grid_segments(nodes).astype(np.int64)


def alpha_expansion(
    unary: np.ndarray,
    pairs: np.ndarray,
    weights: np.ndarray,
    labels: np.ndarray | None = None,
    max_cycles: int = 8,
    exact_binary: bool = True,
) -> ExpansionResult:
    """Minimise eq. (12) by alpha-expansion (module doc).

    unary: (N, K) float64 finite, nats. pairs: (E, 2) int64 node numbers. weights: (E,)
    float64 >= 0, nats. labels: (N,) initial labels in 0..K-1 (default argmin of the unary).
    max_cycles: cycles over all K labels at most.
    exact_binary: with K = 2, solve the binary problem exactly by one cut (``binary_cut``)
        instead of expansion moves (kept only if it lowers the energy, like a move).
    """
    unary = np.asarray(unary, dtype=np.float64)
    if unary.ndim != 2:
        raise expect_shape("alpha_expansion unary", unary.shape, "(N, K)")
    n, k = unary.shape
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (pairs.shape[0],):
        raise expect_shape("alpha_expansion weights", weights.shape, f"({pairs.shape[0]},)")
    if not np.all(np.isfinite(unary)):
        raise SegmentationError("alpha_expansion: the unary potentials must be finite")
    if np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise SegmentationError("alpha_expansion: pair weights must be finite and >= 0")
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
        raise SegmentationError(f"alpha_expansion: pair node numbers outside 0..{n - 1}")
    if labels is None:
        labels = np.argmin(unary, axis=1)
    labels = np.asarray(labels, dtype=np.int64).copy()
    if labels.shape != (n,):
        raise expect_shape("alpha_expansion labels", labels.shape, f"({n},)")
    if n and (labels.min() < 0 or labels.max() >= k):
        raise SegmentationError(f"alpha_expansion: initial labels outside 0..{k - 1}")
    energy = labelling_energy(labels, unary, pairs, weights)
    result = ExpansionResult(labels, energy, [energy])
    if n == 0 or k < 2:
        return result
    if k == 2 and exact_binary:
        proposal = binary_cut(unary, pairs, weights)
        result.moves, result.cycles = 1, 1
        new_energy = labelling_energy(proposal, unary, pairs, weights)
        if new_energy < result.energy:
            result.labels, result.energy = proposal, new_energy
            result.energies.append(new_energy)
        return result
    for _ in range(max_cycles):
        result.cycles += 1
        improved = False
        for alpha in range(k):
            proposal = expansion_move(result.labels, alpha, unary, pairs, weights)
            result.moves += 1
            new_energy = labelling_energy(proposal, unary, pairs, weights)
            if new_energy < result.energy - RELATIVE_ENERGY_TOLERANCE * max(
                1.0, abs(result.energy)
            ):
                result.labels, result.energy = proposal, new_energy
                result.energies.append(new_energy)
                improved = True
        if not improved:
            break
    return result
