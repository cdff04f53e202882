"""Regenerate the arctangent polynomial of ``engine/filters/likelihood.py`` (``ATAN_COEFFICIENTS``).

atan(s) ~ s P(s^2) = sum_j a_j s^(2 j + 1), j = 0..7, on [0, tan(pi/8)] (the compiled
``atan2`` reduces every argument there; atan is odd, so the fit holds on [-tan(pi/8), 0]
too). The fit: least squares of numpy's arctan on the 20001 Chebyshev points of the second
kind of that interval, s_k = b/2 (1 + cos(k pi / 20000)), b = tan(pi/8), solved by
``numpy.linalg.lstsq``. The points cluster at the ends, where an equal-weight fit on a uniform
grid would leave its largest errors, so the result is close to minimax (max error 1.5e-13
rad).

How far the printed digits are determined: the least-squares problem is a Vandermonde system
in s^(2 j + 1) with s <= 0.414, so the high coefficients are ill-determined: another solver
(or another LAPACK) moves a_7 by ~1e-8 relative while moving the polynomial's values by under
one ulp. The polynomial is what the code depends on; ``tests/engine/test_compiled.py`` runs
this script and checks its fit against the code's coefficients on both counts.

Run: ``python tools/fit_arctangent.py`` (prints the tuple to paste into likelihood.py and the
fit's errors) or ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.filters.likelihood import ATAN_COEFFICIENTS, TAN_PI_8

DEGREE = 7
"""P has degree 7 in s^2: 8 coefficients, atan of degree 15."""
NODES = 20001
CHECK_POINTS = 1_000_001
"""The uniform grid on which the errors are measured."""


def chebyshev_points(count: int, upper: float) -> NDArray[np.float64]:
    """The Chebyshev points of the second kind (the extrema of T_{count-1}) of [0, upper]."""
    k = np.arange(count)
    points: NDArray[np.float64] = upper / 2 * (1 + np.cos(k * math.pi / (count - 1)))
    return points


def odd_powers(s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The basis s^(2 j + 1), j = 0..DEGREE: ``(len(s), DEGREE + 1)``."""
    basis: NDArray[np.float64] = s[:, None] ** (2 * np.arange(DEGREE + 1) + 1)
    return basis


def fit() -> NDArray[np.float64]:
    """a_0..a_7 of the least-squares fit described in the module docstring."""
    s = chebyshev_points(NODES, TAN_PI_8)
    solution = np.linalg.lstsq(odd_powers(s), np.arctan(s), rcond=None)[0]
    return np.asarray(solution, dtype=np.float64)


def evaluate(coefficients: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """s P(s^2) by Horner's rule, as the compiled ``atan2`` evaluates it."""
    s2 = s * s
    p = np.zeros_like(s)
    for a in coefficients[:0:-1]:
        p = (p + a) * s2
    values: NDArray[np.float64] = s * (p + coefficients[0])
    return values


def report() -> dict[str, object]:
    """The fit, its max error against numpy's arctan, and its distance from the code's."""
    coefficients = fit()
    code = np.asarray(ATAN_COEFFICIENTS)
    s = np.linspace(0.0, TAN_PI_8, CHECK_POINTS)
    fitted = evaluate(coefficients, s)
    return {
        "interval": [0.0, TAN_PI_8],
        "nodes": NODES,
        "coefficients": [float(a) for a in coefficients],
        "max_error_rad": float(np.abs(fitted - np.arctan(s)).max()),
        "code_max_error_rad": float(np.abs(evaluate(code, s) - np.arctan(s)).max()),
        "max_difference_from_code_rad": float(np.abs(fitted - evaluate(code, s)).max()),
        "max_relative_coefficient_difference": float(np.abs(coefficients / code - 1).max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args()
    result = report()
    if args.json:
        print(json.dumps(result))
        return
    print("ATAN_COEFFICIENTS = (")
    for a in cast(list[float], result["coefficients"]):
        print(f"    {a!r},")
    print(")")
    print(f"max |s P(s^2) - arctan(s)| on [0, tan(pi/8)]: {result['max_error_rad']:.3g} rad")
    print(
        f"against the code's coefficients: values within "
        f"{result['max_difference_from_code_rad']:.2g} rad, coefficients within "
        f"{result['max_relative_coefficient_difference']:.2g} relative"
    )


if __name__ == "__main__":
    try:
        main()
    except BrokenPipeError:  # `| head`: the reader left, nothing to report
        sys.stderr.close()
