"""Grid (point-mass) filter for one-dimensional models (the thesis' algorithm 4).

The state axis [-B, B] (B = the model's ``state_bound``) is cut into G equal cells of width
Delta with centres x_i and edges e_i; w_i is the posterior probability of cell i. One step::

    prediction  w̄_i = sum_j P_ij w_j,
                P_ij = Phi((e_{i+1} - f(x_j, k)) / s) - Phi((e_i - f(x_j, k)) / s)
    update      w_i ∝ w̄_i exp(-(y_k - h(x_i))² / (2 sigma_v²))       (log domain)
    estimate    mean = sum_i w_i x_i,  variance = sum_i w_i x_i² - mean²

P_ij is the exact probability that the Gaussian transition from x_j lands in cell i, so it stays
valid when the process noise s is narrower than a cell (it then moves each cell's mass to the
cell containing f(x_j, k)); tails are computed as upper-tail probabilities, so small cell
probabilities keep full relative precision. Mass leaving [-B, B] is dropped (the posterior is
renormalised).

Cost: O(G x A) per step, A <= G the cells whose weight exceeds ``PRUNE`` x the largest (the
others are left out of the prediction: they carry less than G x PRUNE of the mass), and only
the cells within ``BAND_SIGMAS`` s of f(x_j, k) are evaluated (Phi(-7) ~ 1e-12). Both
truncations sit far below the discretisation error itself (on the classic UNGM the posterior
means at 2000 and 6000 cells differ by ~5e-5 RMS). R problems (Monte Carlo repeats,
observations ``(R, K)``) share P: up to ``SCATTER_PROBLEMS`` of them scatter-add the banded
kernel, more use one dense matrix product.

A step whose posterior vanishes everywhere (no predicted mass left on the grid, or a
non-finite log-likelihood) is flagged degenerate and keeps the prediction (or, if the
prediction left the grid, a uniform posterior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from engine.errors import SpecError
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.scalar import ScalarEstimates, ScalarModel
from engine.geometry import FloatArray
from engine.spec import FilterSpec

PRUNE = 1e-16
BAND_SIGMAS = 7.0
SCATTER_PROBLEMS = 8
"""Up to this many problems, the prediction scatter-adds the banded kernel (no dense P)."""


@dataclass(frozen=True)
class Grid:
    """Cell centres ``(G,)``, the first edge and the cell width."""

    centres: FloatArray
    first_edge: float
    width: float

    @classmethod
    def uniform(cls, bound: float, points: int) -> Grid:
        """G cells covering [-bound, bound]."""
        width = 2.0 * bound / points
        centres = -bound + width * (np.arange(points, dtype=float) + 0.5)
        return cls(centres=centres, first_edge=-bound, width=width)


def cell_probabilities(
    grid: Grid, means: FloatArray, std: float
) -> tuple[NDArray[np.int64], FloatArray]:
    """Probability mass of N(mean_j, std²) in the 2L + 1 cells around each mean,
    L = ceil(BAND_SIGMAS std / width) + 1.

    Returns the index of each mean's first cell ``(A,)`` (cells first_j .. first_j + 2L, possibly
    outside [0, G): mass off the grid) and the masses ``(A, 2L + 1)``. Local cell L contains the
    mean; with c(t) = Phi(-|t|) at the edges (precise in both tails), a cell below the mean has
    mass c(hi) - c(lo), the cell containing it 1 - c(lo) - c(hi), a cell above c(lo) - c(hi).
    """
    half = math.ceil(BAND_SIGMAS * std / grid.width) + 1
    first = np.floor((means - grid.first_edge) / grid.width).astype(np.int64) - half
    offsets = (grid.first_edge + first * grid.width - means) / std  # (A,)
    t = offsets[:, None] + (grid.width / std) * np.arange(2 * half + 2)
    np.abs(t, out=t)
    np.negative(t, out=t)
    c = ndtr(t, out=t)  # c = Phi(-|t|), in place: the largest array of a grid step
    mass = np.empty((means.size, 2 * half + 1))
    np.subtract(c[:, 1 : half + 1], c[:, :half], out=mass[:, :half])
    mass[:, half] = 1.0 - c[:, half] - c[:, half + 1]
    np.subtract(c[:, half + 1 : -1], c[:, half + 2 :], out=mass[:, half + 1 :])
    return first, np.maximum(mass, 0.0, out=mass)


def _padded_cells(
    grid: Grid, means: FloatArray, std: float
) -> tuple[NDArray[np.int64], FloatArray, int]:
    """Cell indices ``(A, B)`` into the grid padded by B = 2L + 1 cells on both sides (so that
    every index is valid; a mean far off the grid is clipped into the padding, where its mass is
    dropped), the masses ``(A, B)``, and B."""
    first, mass = cell_probabilities(grid, means, std)
    band = mass.shape[1]
    start = np.clip(first, -band, grid.centres.size) + band
    return start[:, None] + np.arange(band), mass, band


def transition_kernel(grid: Grid, means: FloatArray, std: float) -> FloatArray:
    """P ``(G, A)``: column j holds the cell probabilities of N(mean_j, std²) on the grid."""
    points = grid.centres.size
    cells, mass, band = _padded_cells(grid, means, std)
    height = points + 2 * band
    flat = np.zeros(means.size * height)
    flat[(np.arange(means.size) * height)[:, None] + cells] = mass
    return flat.reshape(means.size, height)[:, band : band + points].T


def predict(grid: Grid, means: FloatArray, std: float, weights: FloatArray) -> FloatArray:
    """sum_j P_ij w_jr ``(G, R)`` for sources with transition means ``(A,)`` and weights
    ``(A, R)``: a scatter-add per problem for few problems, a matrix product for many."""
    if weights.shape[1] > SCATTER_PROBLEMS:
        return transition_kernel(grid, means, std) @ weights
    points = grid.centres.size
    cells, mass, band = _padded_cells(grid, means, std)
    index = cells.ravel()
    columns = [
        np.bincount(index, (mass * w[:, None]).ravel(), minlength=points + 2 * band)
        for w in weights.T
    ]
    return np.asarray(np.stack(columns, axis=1)[band : band + points], dtype=float)


def _prior_weights(grid: Grid, model: ScalarModel, repeats: int) -> FloatArray:
    weights = transition_kernel(grid, np.array([model.prior_mean]), model.prior_std)[:, 0]
    return np.repeat((weights / weights.sum())[:, None], repeats, axis=1)


def grid_filter(
    model: ScalarModel, observations: FloatArray, points: int = 2000, bound: float | None = None
) -> ScalarEstimates:
    """Point-mass filter on R problems at once (observations ``(R, K)``), G = ``points`` cells
    on [-bound, bound] (default: the model's ``state_bound``)."""
    repeats, steps = observations.shape
    grid = Grid.uniform(model.state_bound if bound is None else bound, points)
    x = grid.centres
    weights = _prior_weights(grid, model, repeats)  # (G, R)
    means, variances = np.empty((repeats, steps)), np.empty((repeats, steps))
    degenerate = np.zeros((repeats, steps), dtype=bool)
    h = model.measurement(x)
    for k in range(1, steps + 1):
        active = np.flatnonzero((weights > PRUNE * weights.max(axis=0)).any(axis=1))
        predicted = predict(
            grid, model.transition(x[active], k), model.process_std, weights[active]
        )  # (G, R)
        innovation = (observations[:, k - 1] - h[:, None]) / model.noise_std
        with np.errstate(divide="ignore"):
            log_post = np.log(predicted) - 0.5 * innovation * innovation
        best = log_post.max(axis=0)
        ok = np.isfinite(best)
        posterior = np.exp(log_post - np.where(ok, best, 0.0))
        total = predicted.sum(axis=0)
        fallback = np.where(total > 0, predicted / np.where(total > 0, total, 1.0), 1.0 / points)
        posterior = np.where(ok, posterior, fallback)
        weights = posterior / posterior.sum(axis=0)
        degenerate[:, k - 1] = ~ok
        means[:, k - 1] = x @ weights
        variances[:, k - 1] = np.maximum((x * x) @ weights - means[:, k - 1] ** 2, 0.0)
    return ScalarEstimates(means, variances, degenerate)


def grid_on_mocap(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """``method: grid`` on a MOCAP scene: rejected (the grid filter is one-dimensional)."""
    reject_grid_on_mocap()


def reject_grid_on_mocap() -> NoReturn:
    """SpecError: the grid filter is one-dimensional, a MOCAP marker state is not (a planar
    scene's markers have 2D positions, a 3D scene's 3D ones)."""
    from engine.methods import CAPABILITIES

    others = ", ".join(f"'{name}'" for name, c in CAPABILITIES.items() if c.kind != "grid")
    raise SpecError(
        "filter.method",
        "method 'grid' is the one-dimensional point-mass filter (used by `python -m engine "
        "ungm`); a MOCAP marker state is not one-dimensional (a position in the plane in a "
        f"planar scene, in space in a 3D one), so choose one of {others}",
    )
