"""The univariate nonstationary growth model (UNGM) experiment of the thesis' section 4.2.

For k = 1..K (K = 100)::

    x_k = 0.5 x_{k-1} + 25 x_{k-1} / (1 + x_{k-1}²) + 8 cos(1.2 (k - 1)) + w_k,
    y_k = x_k² / 20 + v_k,      w_k ~ N(0, sigma_w²),  v_k ~ N(0, sigma_v²)
    x_0 ~ N(0, 5)

Parameter sets: ``classic`` (sigma_w² = 10, sigma_v² = 1; Gordon, Salmond & Smith 1993) and
``thesis`` (sigma_w = 0.003, sigma_v = 1; the thesis does not give its initial state, so the same
x_0 ~ N(0, 5) is used). The filters are given the true model and prior.

Each Monte Carlo repeat r uses seed ``seed + r``: its trajectory and observations come from that
seed's measurement stream and its particle filter from its filter stream
(``engine.run.random_streams``), so a repeat's numbers do not depend on the repeat count
(beyond floating-point summation order).
Methods: the grid filter (near-exact posterior mean: the reference), the bootstrap particle
filter, the EKF, the UKF with the chosen sigma-point parameters (default Wan & van der Merwe's
alpha = 1e-3, beta = 2, kappa = 0) and ``ukf-julier``, the UKF with Julier & Uhlmann's original
unscented transform (alpha = 1, beta = 0, kappa = 2). Per repeat: mean absolute error
mean_k |x̂_k - x_k|, RMSE sqrt(mean_k (x̂_k - x_k)²), and the RMS distance to the grid
filter's posterior mean; the table gives their mean and std over repeats.

CLI: ``python -m engine ungm --params thesis|classic --repeats R --json PATH``
(``add_ungm_parser`` registers it).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.filters.grid import grid_filter
from engine.filters.scalar import (
    ScalarEstimates,
    ScalarModel,
    scalar_bootstrap,
    scalar_ekf,
    scalar_ukf,
)
from engine.geometry import FloatArray
from engine.run import random_streams
from engine.sweeps import mean_std

METHODS = ("grid", "bootstrap", "ekf", "ukf", "ukf-julier")
JULIER_UT = (1.0, 0.0, 2.0)
"""(alpha, beta, kappa) of Julier & Uhlmann's original unscented transform, kappa = 3 - n for a
Gaussian (n = 1): the ``ukf-julier`` row, beside ``ukf`` with the chosen (default Wan & van der
Merwe) parameters."""
BOUND_SIGMAS = 5.0
"""The grid covers |x| <= 41 + 2 BOUND_SIGMAS sigma_w: the UNGM's stationary bound when
|w_k| <= BOUND_SIGMAS sigma_w (|f(x, k)| <= |x| / 2 + 12.5 + 8)."""


@dataclass(frozen=True)
class UngmParams:
    """Noise standard deviations, prior and length of one UNGM parameter set."""

    name: str
    process_std: float
    noise_std: float
    prior_mean: float = 0.0
    prior_std: float = math.sqrt(5.0)
    steps: int = 100
    grid_points: int = 2000


UNGM_PARAMS: dict[str, UngmParams] = {
    "classic": UngmParams("classic", process_std=math.sqrt(10.0), noise_std=1.0),
    # sigma_w is 14x narrower than a cell of a 2000-point grid on [-41, 41]: the grid's own
    # discretisation then dominates its error, which stops changing from about 8000 points.
    "thesis": UngmParams("thesis", process_std=0.003, noise_std=1.0, grid_points=8000),
}


def ungm_transition(x: FloatArray, k: int) -> FloatArray:
    """f(x, k) = 0.5 x + 25 x / (1 + x²) + 8 cos(1.2 (k - 1))."""
    return 0.5 * x + 25.0 * x / (1.0 + x * x) + 8.0 * math.cos(1.2 * (k - 1))


def ungm_transition_slope(x: FloatArray, k: int) -> FloatArray:
    """df/dx = 0.5 + 25 (1 - x²) / (1 + x²)²."""
    return 0.5 + 25.0 * (1.0 - x * x) / (1.0 + x * x) ** 2


def ungm_measurement(x: FloatArray) -> FloatArray:
    """h(x) = x² / 20."""
    return x * x / 20.0


def ungm_measurement_slope(x: FloatArray) -> FloatArray:
    """dh/dx = x / 10."""
    return x / 10.0


def ungm_model(params: UngmParams) -> ScalarModel:
    """The UNGM as a ScalarModel, with a grid range covering its stationary bound and prior."""
    bound = max(41.0 + 2.0 * BOUND_SIGMAS * params.process_std,
                abs(params.prior_mean) + 10.0 * params.prior_std)
    return ScalarModel(
        transition=ungm_transition,
        transition_slope=ungm_transition_slope,
        measurement=ungm_measurement,
        measurement_slope=ungm_measurement_slope,
        process_std=params.process_std,
        noise_std=params.noise_std,
        prior_mean=params.prior_mean,
        prior_std=params.prior_std,
        state_bound=bound,
    )


def simulate_ungm(
    model: ScalarModel, steps: int, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """One trajectory x_0..x_K ``(K + 1,)`` and its observations y_1..y_K ``(K,)``."""
    x = np.empty(steps + 1)
    x[0] = model.prior_mean + model.prior_std * rng.standard_normal()
    process = model.process_std * rng.standard_normal(steps)
    noise = model.noise_std * rng.standard_normal(steps)
    for k in range(1, steps + 1):
        x[k] = model.transition(x[k - 1 : k], k)[0] + process[k - 1]
    return x, model.measurement(x[1:]) + noise


@dataclass(frozen=True)
class UngmResult:
    """Truth ``(R, K + 1)``, observations ``(R, K)``, per method estimates and absolute errors
    ``(R, K)``, per-repeat scores, and the summary table (one row per method)."""

    params: UngmParams
    seeds: list[int]
    particles: int
    grid_points: int
    truth: FloatArray
    observations: FloatArray
    estimates: dict[str, FloatArray]
    errors: dict[str, FloatArray]
    scores: dict[str, dict[str, FloatArray]]
    table: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self, include_arrays: bool = True) -> dict[str, Any]:
        """JSON-ready summary (and arrays as nested lists when asked)."""
        out: dict[str, Any] = {
            "experiment": "ungm",
            "params": self.params.name,
            "process_std": self.params.process_std,
            "noise_std": self.params.noise_std,
            "prior_mean": self.params.prior_mean,
            "prior_std": self.params.prior_std,
            "steps": self.params.steps,
            "repeats": len(self.seeds),
            "seeds": self.seeds,
            "particles": self.particles,
            "grid_points": self.grid_points,
            "table": self.table,
            "scores": {m: {k: v.tolist() for k, v in s.items()} for m, s in self.scores.items()},
        }
        if include_arrays:
            out["truth"] = self.truth.tolist()
            out["observations"] = self.observations.tolist()
            out["estimates"] = {m: v.tolist() for m, v in self.estimates.items()}
            out["errors"] = {m: v.tolist() for m, v in self.errors.items()}
        return out


def run_ungm(
    params: str | UngmParams = "classic",
    repeats: int = 100,
    seed: int = 0,
    particles: int = 1000,
    grid_points: int | None = None,
    methods: tuple[str, ...] = METHODS,
    ukf_alpha: float = 1e-3,
    ukf_beta: float = 2.0,
    ukf_kappa: float = 0.0,
) -> UngmResult:
    """Run the UNGM experiment: ``repeats`` Monte Carlo runs (seeds seed, seed + 1, ...);
    ``grid_points`` defaults to the parameter set's."""
    chosen = UNGM_PARAMS[params] if isinstance(params, str) else params
    grid_points = chosen.grid_points if grid_points is None else grid_points
    if repeats < 1 or particles < 1 or grid_points < 2:
        raise ValueError("repeats and particles must be >= 1 and grid_points >= 2")
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown UNGM method(s) {unknown}; expected some of {list(METHODS)}")
    model = ungm_model(chosen)
    seeds = [seed + r for r in range(repeats)]
    streams = [random_streams(s) for s in seeds]
    runs = [simulate_ungm(model, chosen.steps, simulation) for simulation, _ in streams]
    truth = np.stack([t for t, _ in runs])
    observations = np.stack([y for _, y in runs])

    estimates: dict[str, FloatArray] = {}
    runtimes: dict[str, float] = {}
    flagged: dict[str, int] = {}
    for method in methods:
        started = time.perf_counter()
        result: ScalarEstimates
        if method == "grid":
            result = grid_filter(model, observations, points=grid_points)
        elif method == "bootstrap":
            result = scalar_bootstrap(model, observations, particles, [f for _, f in streams])
        elif method == "ekf":
            result = scalar_ekf(model, observations)
        elif method == "ukf":
            result = scalar_ukf(model, observations, ukf_alpha, ukf_beta, ukf_kappa)
        else:
            result = scalar_ukf(model, observations, *JULIER_UT)
        runtimes[method] = time.perf_counter() - started
        estimates[method] = result.means
        flagged[method] = int(result.degenerate.sum())

    errors = {m: np.abs(e - truth[:, 1:]) for m, e in estimates.items()}
    scores: dict[str, dict[str, FloatArray]] = {}
    table = []
    for method, err in errors.items():
        score = {"mean_error": err.mean(axis=1), "rmse": np.sqrt(np.mean(err * err, axis=1))}
        if "grid" in estimates and method != "grid":
            gap = estimates[method] - estimates["grid"]
            score["rms_from_grid"] = np.sqrt(np.mean(gap * gap, axis=1))
        scores[method] = score
        row: dict[str, Any] = {"method": method, "repeats": repeats}
        for name, values in score.items():
            row[name], row[f"{name}_std"] = mean_std(values.tolist())
        row["runtime_s"] = runtimes[method]
        row["degenerate_steps"] = flagged[method]
        table.append(row)
    return UngmResult(
        params=chosen, seeds=seeds, particles=particles, grid_points=grid_points, truth=truth,
        observations=observations, estimates=estimates, errors=errors, scores=scores, table=table,
    )


def format_table(result: UngmResult) -> str:
    """The methods x (mean error, RMSE) table as text."""
    p = result.params
    lines = [
        f"UNGM '{p.name}' (sigma_w = {p.process_std:g}, sigma_v = {p.noise_std:g}, "
        f"x0 ~ N({p.prior_mean:g}, {p.prior_std**2:g}), {p.steps} steps), "
        f"{len(result.seeds)} repeats, {result.particles} particles, "
        f"{result.grid_points} grid points",
        f"{'method':<10} {'mean error':>20} {'RMSE':>20} {'RMS from grid':>20} {'time s':>8}",
    ]

    def cell(row: dict[str, Any], name: str) -> str:
        if name not in row:
            return f"{'-':>20}"
        std = row[f"{name}_std"]
        return f"{row[name]:9.4g} ± {'-' if std is None else format(std, '<8.3g'):<8}"

    for row in result.table:
        lines.append(
            f"{row['method']:<10} {cell(row, 'mean_error')} {cell(row, 'rmse')} "
            f"{cell(row, 'rms_from_grid')} {row['runtime_s']:8.3f}"
        )
    return "\n".join(lines)


def int_at_least(minimum: int) -> Any:
    """An argparse ``type``: an integer >= ``minimum``, else a one-line message saying so."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


def _ungm_command(args: argparse.Namespace) -> int:
    result = run_ungm(
        params=args.params, repeats=args.repeats, seed=args.seed, particles=args.particles,
        grid_points=args.grid_points, ukf_alpha=args.ukf_alpha, ukf_beta=args.ukf_beta,
        ukf_kappa=args.ukf_kappa,
    )
    print(format_table(result))
    if args.json is not None:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(result.to_json(), handle)
    return 0


def add_ungm_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``ungm`` on an argparse subparsers object; its handler is ``args.handler``."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "ungm", help="the UNGM experiment: grid, bootstrap, EKF and UKF over Monte Carlo repeats",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    parser.add_argument("--params", choices=sorted(UNGM_PARAMS), default="classic")
    parser.add_argument("--repeats", type=int_at_least(1), default=100)
    parser.add_argument("--seed", type=int_at_least(0), default=0,
                        help="first seed (repeat r: seed + r)")
    parser.add_argument("--particles", type=int_at_least(1), default=1000)
    parser.add_argument("--grid-points", type=int_at_least(2), default=None,
                        help="grid filter cells (default: 2000 classic, 8000 thesis)")
    parser.add_argument("--ukf-alpha", type=float, default=1e-3)
    parser.add_argument("--ukf-beta", type=float, default=2.0)
    parser.add_argument("--ukf-kappa", type=float, default=0.0)
    parser.add_argument("--json", metavar="PATH", default=None, help="write the full result")
    parser.set_defaults(handler=_ungm_command)
    return parser
