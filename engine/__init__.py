"""mocap-pf engine: simulate optical motion capture in a plane and reconstruct marker tracks.

numpy/scipy, with the per-frame loops of the particle filters compiled by numba
(``engine/compiled.py``). No HTTP, no database, no settings, no clock (``time.perf_counter``
is only read to report wall times), no global random state: every stochastic function takes a
``numpy.random.Generator``.

Axes, named once and used in every docstring:

- ``T`` frames (time), ``N`` particles, ``M`` markers, ``C`` cameras, ``D`` state dimension
  (2 for a position-only state; the first two state components are always the position).
- Particle arrays are particle-axis first: ``(N, M, D)`` states, ``(N, M)`` log-weights
  (one independent filter per marker column).
- Recordings are time-major: ``(T, M, 2)`` truth and estimates, ``(T, M, C)`` bearings.
- ``NaN`` is the only marker of "not observed" / "no truth".

Data flows one way: spec -> scene -> simulated measurements -> filter -> estimates -> metrics
-> result.
"""

from engine.errors import Cancelled, SpecError
from engine.run import run, warm_up
from engine.spec import FilterSpec, RunSpec, SceneSpec

__all__ = ["Cancelled", "FilterSpec", "RunSpec", "SceneSpec", "SpecError", "run", "warm_up"]
