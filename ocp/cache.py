"""Built OCP problems, kept and reused: :class:`ProblemCache` and its key.

Building an :class:`~ocp.problem.OCPProblem` (and CasADi's expansion and derivative
generation at its first solve) costs seconds; a sweep or a batch worker solves the same
problem many times with new parameters. The cache keeps built problems by
:class:`ProblemKey`, which holds exactly what a built problem depends on:

* the vehicle's **structure**: the vehicle with its final drive and motor reduction set to
  1 (every solve sets the ratios as parameters; the problem's scaling does not depend on
  them);
* the **mesh**: number of nodes and whether the lap is closed (the spacing, curvature and
  widths are parameters);
* the **transcription**: its name and degree;
* the **options** that change the NLP or its solver instance
  (:meth:`~ocp.problem.SolverOptions.build_key`: every field but the solve strategy);
* whether the **energy block** is in (a different NLP).

Two keys are equal exactly when the problems would be built the same.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from hybridlap.params import Vehicle

from .problem import OCPProblem, SolverOptions
from .transcription import Transcription, make_transcription


def structure(vehicle: Vehicle) -> Vehicle:
    """Return the vehicle with its ratios set to 1: what a built problem depends on.

    Parameters
    ----------
    vehicle : Vehicle
        The car.

    Returns
    -------
    Vehicle
        The same car with ``driveline.final_drive`` (and ``motor_ratio``, with a motor) 1.
    """
    over = {"driveline.final_drive": 1.0}
    if vehicle.motor is not None:
        over["driveline.motor_ratio"] = 1.0
    return vehicle.with_(over)


@dataclass(frozen=True)
class ProblemKey:
    """What a built problem depends on (see the module docstring).

    Attributes
    ----------
    structure : Vehicle
        The vehicle with its ratios set to 1 (:func:`structure`).
    n_points : int
        Mesh nodes.
    closed : bool
        Periodic lap or open lap.
    transcription : tuple
        ``(name, degree)`` of the transcription (degree 0 for trapezoidal).
    options : tuple
        :meth:`SolverOptions.build_key`.
    energy : bool
        With the battery and fuel block.
    """

    structure: Vehicle
    n_points: int
    closed: bool
    transcription: tuple
    options: tuple
    energy: bool

    @classmethod
    def of(cls, vehicle: Vehicle, n_points: int, closed: bool,
           transcription: str | Transcription = "trapezoidal",
           options: SolverOptions | None = None, energy: bool = False) -> ProblemKey:
        """Return the key of a problem.

        Parameters
        ----------
        vehicle : Vehicle
            The car (its ratios are ignored).
        n_points : int
            Mesh nodes.
        closed : bool
            Periodic lap or open lap.
        transcription : str or Transcription
            As :func:`~ocp.transcription.make_transcription`.
        options : SolverOptions, optional
            Solver options (default ``SolverOptions()``).
        energy : bool
            With the energy block.
        """
        tr = make_transcription(transcription)
        opts = options or SolverOptions()
        return cls(structure(vehicle), int(n_points), bool(closed),
                   (tr.name, int(getattr(tr, "degree", 0))), opts.build_key(), bool(energy))


class ProblemCache:
    """Built problems by :class:`ProblemKey`, the least recently used dropped first.

    Parameters
    ----------
    maxsize : int
        Problems kept (each holds a CasADi solver: tens of MB at 1 m on 800 m).
    """

    def __init__(self, maxsize: int = 8):
        if int(maxsize) < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize!r}")
        self.maxsize = int(maxsize)
        self._items: OrderedDict[ProblemKey, OCPProblem] = OrderedDict()
        self.builds = 0  #: problems built by this cache

    def get(self, vehicle: Vehicle, n_points: int, closed: bool,
            transcription: str | Transcription = "trapezoidal",
            options: SolverOptions | None = None, energy: bool = False) -> OCPProblem:
        """Return the problem for these arguments, building it if it is not kept.

        Parameters
        ----------
        vehicle, n_points, closed, transcription, options, energy
            As :meth:`ProblemKey.of`.

        Returns
        -------
        OCPProblem
            Built for the vehicle's structure (its ratios are set at each solve).
        """
        key = ProblemKey.of(vehicle, n_points, closed, transcription, options, energy)
        prob = self._items.get(key)
        if prob is None:
            prob = OCPProblem(key.structure, key.n_points, key.closed,
                              make_transcription(transcription), options or SolverOptions(),
                              energy=key.energy)
            self.builds += 1
            self._items[key] = prob
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
        else:
            self._items.move_to_end(key)
        return prob

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Any) -> bool:
        return key in self._items

    def keys(self) -> list[ProblemKey]:
        """Return the keys kept, least recently used first."""
        return list(self._items)

    def clear(self) -> None:
        """Drop every problem (e.g. after the physics changed in a test)."""
        self._items.clear()


#: the process's cache, used by :func:`ocp.solve` and :func:`ocp.get_problem`
PROBLEMS = ProblemCache()
