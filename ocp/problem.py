"""The minimum-lap-time NLP: built once, re-solved with new parameters.

Fixed quantities (track curvature, mesh, widths, ratio bounds, start speed) are
``opti.parameter``s, so a sweep or a batch worker re-solves without rebuilding. The
final drive and motor reduction are always decision variables bounded by parameters:
equal bounds fix them, distinct bounds free them.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, fields, replace
from typing import Any

import casadi as ca
import numpy as np

from hybridlap import physics as ph
from hybridlap.energy import add_energy
from hybridlap.errors import InputError
from hybridlap.params import RATIO_PATHS, G, Vehicle  # noqa: F401 - RATIO_PATHS kept here too
from hybridlap.result import LapResult
from hybridlap.track import Track

from .budget import (
    LPS_TOL_J,
    RHO_0,
    RHO_MAX,
    EnergyBlock,
    lps_energy,
    lps_free_start,
    meets_budgets,
)
from .model import (
    TaylorODE,
    build_model,
    cap_inverse,
    control_scales,
    n_controls,
    split_controls,
    split_guess,
    split_tie_break,
)
from .transcription import Transcription, make_transcription

V_SCALE = 20.0  #: m/s, speed scale (order one for 5-40 m/s)
RATIO_SCALE = (5.0, 3.0)  #: scales of final drive and motor reduction (-)
#: Ipopt options of a re-solve from the problem's own last lap (``fast_resolve``): a small
#: first barrier and no push of the start off its bounds, so a start at the optimum of a
#: neighbouring problem stays there (docs/decisions/0013)
RESOLVE_IPOPT = {"mu_init": 1e-6, "warm_start_bound_push": 1e-9,
                 "warm_start_mult_bound_push": 1e-9}


#: allowed values of the string options of :class:`SolverOptions`
CHOICES: dict[str, tuple[str, ...]] = {
    "mu_strategy": ("adaptive", "monotone"),
    "mu_globalization": ("obj-constr-filter", "kkt-error", "never-monotone-mode"),
    "linear_solver": ("mumps", "spral"),
    "stages": ("joint", "two_stage"),
    "split_tie_break": ("engine_use", "motor_idle"),
}


@dataclass(frozen=True)
class SolverOptions:
    """Ipopt options and the solve strategy (quiet by default; ``verbose`` prints Ipopt's log).

    Every field is checked when the options are made: an unknown name (through
    :meth:`from_dict`, or ``SolverOptions(**d)``), a value of the wrong type or range, or an
    ``extra`` key that is not an Ipopt option is an :class:`~hybridlap.errors.InputError`
    (a ``TypeError`` for an unknown keyword argument) naming the key.

    Attributes
    ----------
    max_iter : int
        Ipopt's iteration cap (-).
    tol, acceptable_tol : float
        Ipopt's convergence and acceptable tolerances (-).
    mu_strategy : str
        Ipopt's barrier strategy (``"adaptive"`` or ``"monotone"``).
    mu_max : float
        Cap on the adaptive barrier parameter (-): uncapped, a QSS warm start can drift
        to a crawling lap that never converges.
    expand : bool
        Turn the NLP into SX (the engine B-spline stays one call node).
    smoothing : float
        Weight of a penalty on control changes between mesh nodes, relative to the lap
        time (-): it suppresses the odd-even chatter trapezoidal collocation allows.
    mumps_pivot_order : int or None
        MUMPS's fill-reducing ordering; None picks per problem.
    mu_globalization : str or None
        Ipopt's ``adaptive_mu_globalization``; None picks per problem (with the energy
        block ``"never-monotone-mode"``).
    simple_bounds : bool or None
        Hand bounds on single variables to Ipopt as variable bounds (CasADi's
        ``detect_simple_bounds``), the result projected back into them (Ipopt's
        ``honor_original_bounds``). None, the default (``"auto"`` in a job file): on
        without the energy block, off with it, where it moved the start off its bounds
        (docs/decisions/0002, 0009).
    linear_solver : str
        Ipopt's linear solver (``"mumps"``; ``"spral"`` ships in the same wheel).
    stages : str
        With free ratios: ``"two_stage"`` (a lap at fixed ratios, then the joint solve from
        it) or ``"joint"`` (one run from the refined QSS optimum of the ratios, falling
        back to two stages if it fails or is slower than the QSS check allows).
    warm_start : bool or None
        Start a re-solve from an earlier lap's primal values and constraint multipliers
        (Ipopt's ``warm_start_init_point``); with free ratios, the second stage from the
        first's. None, the default (``"auto"``): on without the energy block, off with
        it (docs/decisions/0009).
    spline_pieces : bool
        Evaluate the engine envelope's spline in the NLP as SX polynomial pieces (a table
        lookup at ``floor`` of the shaft speed, zero derivative) instead of the B-spline
        call node of :func:`hybridlap.physics.engine_force_max`. The same spline (equal
        to 1e-12 relative); the Hessian evaluation is 1.6x faster, the solver's creation
        2.5 s slower, and the rounding differences change Ipopt's path, so it is an
        option, not the default (docs/ocp_speed.md).
    spline_taylor : bool or None
        Take the NLP's Jacobian and Hessian with the engine envelope's spline as its
        second-order Taylor polynomial about each point's own shaft speed, whose value,
        slope and curvature are the spline's there, so the derivatives are the exact ones
        (equal to rounding), computed as SX arithmetic without the spline's call nodes
        (:func:`taylor_derivatives`; an iteration 1.3-1.45x cheaper at 800 points,
        docs/ocp_speed.md). None, the default (``"auto"``): on without the energy block
        and without ``spline_pieces``, off with either (the energy NLP's local minima are
        reached from starts moved by a rounding: docs/decisions/0010).
    split_tie_break : str
        Which of the equally fast laps a hybrid without an energy budget (and without
        ``driveline.load_point_shifting``) gets, where the engine/motor split does not
        change the lap time: ``"engine_use"`` (default) the least engine (a convex cost
        of 1e-3 times the mean engine fraction: the motor drives first, and charging the
        battery through the engine costs more engine, so it is avoided, though only as a
        preference), ``"motor_idle"`` the motor idle while the engine drives (1e-2 times
        the mean of engine fraction x motor force squared: the term before 2026-12-17,
        non-convex, up to 1.6x the iterations and more charging through the engine).
    total_force : bool or None
        Without the energy block: one longitudinal tyre force per node as the NLP's
        control instead of the engine fraction, the motor force and the brake force
        (:func:`ocp.model.build_model`), below the engine's and the motor's envelopes
        together. Without an energy budget the split does not change the lap, so the lap
        is found without it and split after the solve (:func:`ocp.model.split_forces`:
        the motor first, regeneration before the friction brakes); ``split_tie_break``
        is then unused. Always off with the energy block. None (``"auto"``, the
        default): on without the energy block, and :func:`ocp.solve` turns it off where
        a ratio is free (the joint run ended in another local optimum of the ratios,
        docs/decisions/0011). With ``cap_rows`` on, the laps and energy totals are the
        split model's (decision 0012: the speed caps' approach rows keep the force from
        ringing between nodes); without them, do not read its energy channels.
    cap_rows : bool or None
        Each speed cap's approach row, ``a_x <= v_cap (v_cap - v) / L`` with ``L`` 0.6
        times the mesh's longest step (:data:`ocp.model.CAP_APPROACH`): the car reaches
        a cap within about one step and holds it with the force at the resistance at
        every node, instead of a force that rings between nodes (decision 0012). None
        (default): on without the energy block, off with it (that NLP, and the lap
        without budget that starts it, keep the rows they were measured with), and
        :func:`ocp.solve` turns it off where a ratio is free (there it cost CPU and
        moved ``paper_800m`` to the slower of two optima of the ratios).
    fast_resolve : bool or None
        A re-solve from the problem's own last lap on the same track (a sweep's next step,
        or the same lap again), at fixed ratios, with ``warm_start`` and one force, runs a
        second Ipopt instance with :data:`RESOLVE_IPOPT` (the start not pushed off its
        bounds; a key of ``extra`` overrides its entry): about a third of the iterations.
        If it fails, the first instance runs from the same start
        (``stats["fast_resolve_retry"]`` holds the failed status). Cold starts, free
        ratios and the split model keep the first instance (decision 0013). None
        (default): on without the energy block. ``stats["fast_resolve"]`` says whether a
        lap came from the second instance.
    verbose : bool
        Print Ipopt's iteration log.
    extra : dict
        Further Ipopt options by name.
    """

    max_iter: int = 3000
    tol: float = 1e-8
    acceptable_tol: float = 1e-5
    mu_strategy: str = "adaptive"
    mu_max: float = 1e-3
    expand: bool = True
    smoothing: float = 1e-6
    mumps_pivot_order: int | None = None
    mu_globalization: str | None = None
    simple_bounds: bool | None = None
    linear_solver: str = "mumps"
    stages: str = "two_stage"
    warm_start: bool | None = None
    spline_pieces: bool = False
    spline_taylor: bool | None = None
    split_tie_break: str = "engine_use"
    total_force: bool | None = None
    cap_rows: bool | None = None
    fast_resolve: bool | None = None
    verbose: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> InputError:
            return InputError(f"solver option {name} = {getattr(self, name)!r}: expected "
                              f"{expected}", "SolverOptions", name)

        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) \
                or self.max_iter < 1:
            raise bad("max_iter", "a whole number >= 1")
        for name in ("tol", "acceptable_tol", "mu_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise bad(name, "a number > 0")
        if isinstance(self.smoothing, bool) or not isinstance(self.smoothing, int | float) \
                or not (math.isfinite(self.smoothing) and self.smoothing >= 0):
            raise bad("smoothing", "a number >= 0")
        for name in ("expand", "verbose", "spline_pieces"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "true or false")
        for name in ("simple_bounds", "warm_start", "spline_taylor", "total_force",
                     "cap_rows", "fast_resolve"):
            if getattr(self, name) == "auto":  # a job file's spelling of None
                object.__setattr__(self, name, None)
            if getattr(self, name) is not None and not isinstance(getattr(self, name), bool):
                raise bad(name, 'true, false, "auto" or none')
        if self.spline_taylor and self.spline_pieces:
            raise bad("spline_taylor", "false or \"auto\" with spline_pieces = true (two "
                      "ways of evaluating the same spline)")
        if self.mumps_pivot_order is not None and (
                isinstance(self.mumps_pivot_order, bool)
                or self.mumps_pivot_order not in range(8)):
            raise bad("mumps_pivot_order", "none or a whole number 0..7")
        for name, allowed in CHOICES.items():
            v = getattr(self, name)
            if v is None and name == "mu_globalization":
                continue
            if v not in allowed:
                raise bad(name, "one of " + ", ".join(allowed))
        if not isinstance(self.extra, dict) or not all(isinstance(k, str)
                                                       for k in self.extra):
            raise bad("extra", "a table of Ipopt options by name")
        if self.extra:
            _check_ipopt_options(self.extra)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "options") -> SolverOptions:
        """Return options from a dict (a job file's ``[ocp.options]``), checking its keys.

        Parameters
        ----------
        data : dict
            Field names and values.
        source : str
            Where the dict came from, for the error message.

        Raises
        ------
        InputError
            For a key that is not a field (naming it and the valid keys) or a bad value.
        """
        names = [f.name for f in fields(cls)]
        for k in data:
            if k not in names:
                raise InputError(f"unknown solver option {k!r}; expected one of "
                                 f"{', '.join(names)}", source, k)
        return cls(**data)

    def build_key(self) -> tuple:
        """Return what a built problem depends on: every field but ``stages``, in order.

        Used in :class:`ocp.cache.ProblemKey`; ``extra`` enters as its sorted items.
        """
        out = []
        for f in fields(self):
            if f.name == "stages":
                continue
            v = getattr(self, f.name)
            out.append((f.name, tuple(sorted((k, repr(x)) for k, x in v.items()))
                        if isinstance(v, dict) else v))
        return tuple(out)

    def uses(self, name: str, energy: bool = False) -> bool:
        """Return whether one of the per-problem options is on.

        Parameters
        ----------
        name : str
            ``"simple_bounds"``, ``"warm_start"``, ``"spline_taylor"``, ``"total_force"``,
            ``"cap_rows"`` or ``"fast_resolve"``.
        energy : bool
            For the problem with the energy block (None means off there, on elsewhere;
            ``total_force`` is always off there).
        """
        v = getattr(self, name)
        if name == "total_force" and energy:  # the energy block needs the split
            return False
        if v is None and name == "spline_taylor":
            return not energy and not self.spline_pieces
        return (not energy) if v is None else bool(v)

    def resolved(self, energy: bool) -> SolverOptions:
        """Return these options with ``None`` resolved for one kind of problem.

        ``None`` in ``simple_bounds``, ``warm_start``, ``spline_taylor``,
        ``total_force``, ``cap_rows`` and ``fast_resolve`` becomes its value for a
        problem with (``energy``) or without the energy block.
        ``resolved(energy=True)`` gives the options of the lap without budget that starts
        a budgeted solve: the budgeted solve depends on its start, and was measured from
        that lap solved with the first five off (docs/decisions/0009, 0012; the sixth
        only acts on re-solves).

        Parameters
        ----------
        energy : bool
            For the problem with the energy block.
        """
        return replace(self, simple_bounds=self.uses("simple_bounds", energy),
                       warm_start=self.uses("warm_start", energy),
                       spline_taylor=self.uses("spline_taylor", energy),
                       total_force=self.uses("total_force", energy),
                       cap_rows=self.uses("cap_rows", energy),
                       fast_resolve=self.uses("fast_resolve", energy))

    def casadi(self, energy: bool = False) -> dict[str, Any]:
        """Return the CasADi options of an Ipopt ``nlpsol`` for these options.

        Parameters
        ----------
        energy : bool
            For the problem with the energy block (the defaults above).
        """
        order = self.mumps_pivot_order
        if order is None:
            order = 0 if energy else 7
        glob = self.mu_globalization
        if glob is None and energy:
            glob = "never-monotone-mode"
        simple = self.uses("simple_bounds", energy)
        opts = {
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.acceptable_tol": self.acceptable_tol,
            "ipopt.mu_strategy": self.mu_strategy,
            "ipopt.mu_max": self.mu_max,
            "ipopt.linear_solver": self.linear_solver,
            "ipopt.print_level": 5 if self.verbose else 0,
            "ipopt.sb": "yes",
            "print_time": bool(self.verbose),
            "expand": bool(self.expand),
            "detect_simple_bounds": simple,
        }
        if simple:
            # Ipopt relaxes variable bounds by bound_relax_factor; project the result back
            opts["ipopt.honor_original_bounds"] = "yes"
        if self.uses("warm_start", energy):
            opts["ipopt.warm_start_init_point"] = "yes"
        if self.linear_solver == "mumps":
            opts["ipopt.mumps_pivot_order"] = int(order)
        if glob is not None:
            opts["ipopt.adaptive_mu_globalization"] = glob
        opts.update({k if "." in k else f"ipopt.{k}": v for k, v in self.extra.items()})
        return opts


_IPOPT_CHECKED: set[tuple] = set()


def _check_ipopt_options(extra: dict[str, Any]) -> None:
    """Raise InputError for an ``extra`` key or value Ipopt (through CasADi) refuses."""
    key = tuple(sorted((k, repr(v)) for k, v in extra.items()))
    if key in _IPOPT_CHECKED:
        return
    x = ca.SX.sym("x")
    quiet = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
             "error_on_fail": False}

    def bad(k: str, v: Any, why: str) -> InputError:
        return InputError(f"solver option extra.{k} = {v!r}: {why}", "SolverOptions",
                          f"extra.{k}")

    def refused(opts: dict[str, Any]) -> bool:
        trial = ca.nlpsol("check", "ipopt", {"x": x, "f": x * x}, {**opts, **quiet})
        trial(x0=1.0)
        return trial.stats().get("return_status") == "Invalid_Option"

    names = {k: k if "." in k else f"ipopt.{k}" for k in extra}
    for k, v in extra.items():  # names and types: refused when the solver is made
        try:
            ca.nlpsol("check", "ipopt", {"x": x, "f": x * x}, {names[k]: v, **quiet})
        except RuntimeError as exc:
            why = str(exc).strip().splitlines()[-1].split(": ", 1)[-1]
            raise bad(k, v, f"{why} (expected an Ipopt option by name, of its type)") \
                from None
    for k, v in extra.items():  # the output options the trial below must not touch
        if names[k] in ("ipopt.print_level", "ipopt.file_print_level") and (
                isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 12):
            raise bad(k, v, "expected a whole number 0..12")
        if names[k] == "ipopt.sb" and v not in ("yes", "no"):
            raise bad(k, v, 'expected "yes" or "no"')
    # values: Ipopt checks them only when it runs, so one run of a one-variable problem
    # with every other Ipopt option together (some work only together: a linear solver
    # and the library that holds it)
    skip = {"ipopt.print_level", "ipopt.file_print_level", "ipopt.sb", "ipopt.output_file",
            "ipopt.option_file_name"}
    trial = {names[k]: v for k, v in extra.items()
             if names[k].startswith("ipopt.") and names[k] not in skip}
    if trial and refused(trial):
        alone = [k for k in extra if names[k] in trial and refused({names[k]: extra[k]})]
        if alone:
            k = alone[0]
            raise bad(k, extra[k], "Ipopt refuses the value (Invalid_Option; e.g. a "
                      "linear solver this Ipopt does not have: mumps and spral are)")
        raise InputError(f"solver options extra = {extra!r}: Ipopt refuses them together "
                         "(Invalid_Option)", "SolverOptions", "extra")
    _IPOPT_CHECKED.add(key)


class OCPProblem:
    """A minimum-lap-time problem for one vehicle on a mesh of a given size.

    Parameters
    ----------
    vehicle : Vehicle
        The car; its tables and constants define the problem's structure.
    n_points : int
        Mesh nodes (the track is resampled to this many points).
    closed : bool
        Periodic flying lap, or an open lap from a start speed.
    transcription : str or Transcription
        ``"trapezoidal"`` (default) or ``"radau"`` / ``Radau(degree)``.
    options : SolverOptions, optional
        Ipopt options.
    energy : bool
        Add the battery and fuel states and their per-lap budgets (:mod:`ocp.budget`);
        the budgets are then arguments of :meth:`solve`.
    """

    def __init__(self, vehicle: Vehicle, n_points: int, closed: bool,
                 transcription: str | Transcription = "trapezoidal",
                 options: SolverOptions | None = None, energy: bool = False):
        t0 = time.perf_counter()
        self.vehicle = vehicle
        self.closed = bool(closed)
        self.m = int(n_points)
        self.n = self.m if self.closed else self.m - 1
        self.transcription = make_transcription(transcription)
        self.options = options or SolverOptions()
        self.total_force = self.options.uses("total_force", energy)
        self.cap_rows = self.options.uses("cap_rows", energy)
        self.model = build_model(vehicle, self.options.spline_pieces,
                                 self.options.uses("spline_taylor", energy), self.total_force,
                                 self.cap_rows)
        # the model whose outputs report a lap (the split's controls)
        self.report_model = build_model(vehicle, self.options.spline_pieces) \
            if self.total_force else self.model
        veh, mg = vehicle, vehicle.mass * G
        opti = ca.Opti()
        self.opti = opti
        # parameters
        self.P_kappa = opti.parameter(1, self.m)
        self.P_h = opti.parameter(1, self.n)
        self.P_cap = opti.parameter()  # 1 / the speed caps' approach length (1/m)
        self.P_wl = opti.parameter(1, self.m)
        self.P_wr = opti.parameter(1, self.m)
        self.P_plo = opti.parameter(2)
        self.P_phi = opti.parameter(2)
        self.P_v0 = opti.parameter()
        self.P_tref = opti.parameter()
        # scales: fixed, independent of the ratios, so one built problem serves any gearing
        self.sx = np.array([V_SCALE, 1.0, 0.2])
        nu = self.model.n_controls
        self.su = control_scales(vehicle, self.total_force)
        self.p_scale = np.array(RATIO_SCALE)
        ps = opti.variable(2)
        self.p_var = ps
        p = ca.diag(self.p_scale) @ ps
        self.p = p
        ratio_con = opti.bounded(self.P_plo, p, self.P_phi)
        opti.subject_to(ratio_con)
        self.ratio_dual = opti.dual(ratio_con)
        dis = self.transcription.discretise(opti, self.model.ode, self.n, self.closed,
                                            self.sx, self.su, ca.vertcat(p, self.P_cap),
                                            self.P_h, self.P_kappa,
                                            self.P_wl, self.P_wr)
        self.dis = dis
        xp, up = dis.x_path, dis.u_path
        half = 0.5 * veh.width
        opti.subject_to(ca.vec(dis.g_path) <= 0)
        # track edges as two-sided bounds in the parameters: at zero width Ipopt then sees
        # an equality, not two opposed inequalities with an empty interior
        xn = dis.x_nodes
        if xp is not xn:
            opti.subject_to(opti.bounded(ca.vec(half - dis.wr_path), ca.vec(xp[1, :]),
                                         ca.vec(dis.wl_path - half)))
        opti.subject_to(opti.bounded(ca.vec(half - self.P_wr), ca.vec(xn[1, :]),
                                     ca.vec(self.P_wl - half)))
        if self.total_force:  # braking: the friction brakes' bound (regeneration aside)
            opti.subject_to(ca.vec(up[0, :]) / mg >= -4.0 * veh.tyre.mu_x)
        else:
            opti.subject_to(opti.bounded(0.0, ca.vec(up[0, :]), 1.0))
            opti.subject_to(opti.bounded(0.0, ca.vec(up[2, :]) / mg, 4.0 * veh.tyre.mu_x))
        opti.subject_to(opti.bounded(-1.2, ca.vec(xn[2, :]), 1.2))
        opti.subject_to(ca.vec(xn[0, :]) >= 0)
        if not self.closed:
            opti.subject_to(xn[0, 0] == self.P_v0)
        # objective: lap time, scaled, plus a tiny smoothing of the controls, friction
        # brakes after regeneration
        T = ca.sum2(dis.dt)
        self.T = T
        du = ca.diff(dis.u_nodes, 1, 1) if not self.closed else \
            ca.horzcat(dis.u_nodes[:, 1:], dis.u_nodes[:, 0]) - dis.u_nodes
        # du per node pair, scaled: e (-), F_m and F_b (per m g), c (per 0.05 1/m)
        w = self.options.smoothing
        if self.total_force:  # F_x (per m g), c (per 0.05 1/m)
            reg = w * (ca.sumsqr(du[0, :] / mg) + ca.sumsqr(du[1, :] / 0.05)) / self.n
        else:
            reg = w * (ca.sumsqr(du[0, :]) + ca.sumsqr(du[1, :] / mg)
                       + ca.sumsqr(du[2, :] / mg) + ca.sumsqr(du[3, :] / 0.05)) / self.n \
                + 1e-4 * ca.sum2(dis.u_nodes[2, :] / mg) / self.n
        if nu == (3 if self.total_force else 5):  # the axle split (-), where it is free
            reg = reg + w * ca.sumsqr(du[nu - 1, :]) / self.n
        if veh.motor is not None and not veh.driveline.load_point_shifting and not energy \
                and not self.total_force:
            # where the split does not change the lap (part load, a speed limit), break the
            # tie so that the engine does not charge through the motor (docs/ocp_speed.md,
            # session 8); the energy block forbids that outright and needs neither term
            w_tb, per_node = split_tie_break(self.options.split_tie_break, dis.u_nodes[0, :],
                                             dis.u_nodes[1, :] / mg)
            reg = reg + w_tb * ca.sum2(per_node) / self.n
        self.energy: EnergyBlock | None = None
        if energy:  # battery and fuel states, budgets as parameters (ocp.budget)
            self.energy = EnergyBlock(self)
            reg = reg + self.energy.objective
        self.reg = reg
        opti.minimize(T / self.P_tref + reg)
        self._derivs: dict[str, Any] = {}
        if self.spline_taylor:
            self._derivs = taylor_derivatives(opti, self.model.ode.q_exprs,
                                              self.model.ode.q_full_exprs)
        # the NLP as Opti states it, solved by our own Ipopt instances (built on first use)
        self._nlp = {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}
        self._bounds = ca.Function("bounds", [opti.p], [opti.lbg, opti.ubg])
        self._solvers: dict[str, Any] = {}
        self.build_time = time.perf_counter() - t0
        #: the last converged solution: (solution id, track fingerprint, x, lam_g)
        self._last: tuple[int, bytes, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ solving
    @property
    def warm(self) -> bool:
        """Whether a solve starts from the last lap's multipliers (``warm_start``)."""
        return self.options.uses("warm_start", self.energy is not None)

    @property
    def simple_bounds(self) -> bool:
        """Whether single-variable bounds are Ipopt's variable bounds (``simple_bounds``)."""
        return self.options.uses("simple_bounds", self.energy is not None)

    @property
    def spline_taylor(self) -> bool:
        """Whether the derivatives use the spline's Taylor data (``spline_taylor``)."""
        return isinstance(self.model.ode, TaylorODE)

    def set_solver_options(self, options: SolverOptions) -> None:
        """Replace the Ipopt options (rebuilds the solver, not the problem).

        Parameters
        ----------
        options : SolverOptions
            The new options.
        """
        self.options = options
        self._solvers = {}

    def casadi_options(self, options: SolverOptions | None = None) -> dict[str, Any]:
        """Return the CasADi options of this problem's Ipopt instances.

        :meth:`SolverOptions.casadi` for this problem, with Ipopt's wall time recorded and
        its own derivative functions
        (``spline_taylor``) in CasADi's ``cache`` option: a solver re-created without
        them would differentiate through the spline's call nodes again.

        Parameters
        ----------
        options : SolverOptions, optional
            Default: the problem's.
        """
        opts = (options or self.options).casadi(self.energy is not None)
        opts["record_time"] = True  # Ipopt's wall time in the stats (t_wall_total)
        if self._derivs:
            opts["cache"] = dict(self._derivs)
        return opts

    @property
    def fast_resolve(self) -> bool:
        """Whether re-solves from the last lap at fixed ratios use the second instance."""
        return self.options.uses("fast_resolve", self.energy is not None) and self.warm \
            and self.total_force

    def ipopt_solver(self, resolve: bool = False) -> Any:
        """Return the CasADi Ipopt instance (``nlpsol``) that solves this problem.

        Built on first use. The re-solve instance (``fast_resolve``) takes every
        derivative function of the first one, so it is built in about 0.1 s instead of
        the seconds of a new derivative generation.

        Parameters
        ----------
        resolve : bool
            The instance for a re-solve from the problem's own lap.

        Returns
        -------
        casadi.Function
        """
        key = "resolve" if resolve else "cold"
        if key not in self._solvers:
            opts = self.instance_options(resolve)
            if resolve:
                cold = self.ipopt_solver(False)
                opts["cache"] = {nm: cold.get_function(nm) for nm in cold.get_function()}
                opts["expand"] = False  # the cached functions are already SX
            self._solvers[key] = ca.nlpsol(f"ocp_{key}", "ipopt", self._nlp, opts)
        return self._solvers[key]

    def instance_options(self, resolve: bool = False) -> dict[str, Any]:
        """Return the CasADi options of the cold or the re-solve Ipopt instance.

        :meth:`casadi_options`; the re-solve instance adds :data:`RESOLVE_IPOPT` where
        ``extra`` does not set the same option.

        Parameters
        ----------
        resolve : bool
            The re-solve instance's.
        """
        opts = {**self.casadi_options(), "error_on_fail": False}
        if resolve:
            for k, v in RESOLVE_IPOPT.items():  # a key of ``extra`` (as given) wins
                opts.setdefault(f"ipopt.{k}", v)
        return opts

    def _args(self) -> dict[str, Any]:
        """Ipopt's inputs from the values and initial guesses set on the Opti stack."""
        o = self.opti
        dbg = o.debug
        p = dbg.value(o.p, dbg.value_parameters())
        lbg, ubg = self._bounds(p)
        return {"x0": dbg.value(o.x, dbg.initial()), "p": p, "lbg": lbg, "ubg": ubg,
                "lam_g0": dbg.value(o.lam_g, dbg.initial())}

    def _call(self, resolve: bool, args: dict[str, Any]) -> tuple[dict[str, Any],
                                                                   dict[str, Any]]:
        """One Ipopt run on the cold or the re-solve instance; its output and stats."""
        solver = self.ipopt_solver(resolve)
        out = solver(**args)
        return out, solver.stats()

    def _set_track(self, track: Track) -> Track:
        tr = track if track.n == self.m else _resample_to(track, self.m)
        if tr.closed != self.closed:
            raise ValueError("track closed flag does not match the problem")
        o = self.opti
        o.set_value(self.P_kappa, tr.kappa.reshape(1, -1))
        o.set_value(self.P_h, tr.ds.reshape(1, -1))
        o.set_value(self.P_cap, cap_inverse(tr.ds))
        o.set_value(self.P_wl, tr.w_left.reshape(1, -1))
        o.set_value(self.P_wr, tr.w_right.reshape(1, -1))
        return tr

    def solve(self, track: Track, final_drive: float | tuple[float, float],
              motor_ratio: float | tuple[float, float], guess: LapResult,
              v0: float = 0.0, battery_budget: float | None = None,
              charge_sustaining: bool = False,
              fuel_budget: float | None = None) -> LapResult:
        """Solve on ``track`` with ratios fixed (a number) or free (a ``(lo, hi)`` pair).

        Parameters
        ----------
        track : Track
            Resampled to the problem's size if needed.
        final_drive, motor_ratio : float or (float, float)
            A fixed value, or bounds for a free ratio.
        guess : LapResult
            Initial guess (QSS or an earlier OCP result) on the same track.
        v0 : float
            Start speed (m/s) of an open lap.
        battery_budget : float, optional
            Cap on the lap's net battery energy (J); ``None``: unlimited. Needs a
            problem built with ``energy=True``, as do the next two.
        charge_sustaining : bool
            Net battery energy 0 over the lap.
        fuel_budget : float, optional
            Cap on the lap's fuel (kg).

        Returns
        -------
        LapResult
            ``success`` False, with Ipopt's status, if it did not converge. Battery and
            fuel channels and totals by :func:`hybridlap.energy.add_energy`.
        """
        if self.energy is None and (battery_budget is not None or charge_sustaining
                                    or fuel_budget is not None):
            raise ValueError("energy budgets need a problem built with energy=True")
        t0 = time.perf_counter()
        tr = self._set_track(track)
        veh = self.vehicle
        o = self.opti
        lo, hi = [], []
        for val in (final_drive, motor_ratio):
            a, b = (val, val) if np.isscalar(val) else val
            lo.append(float(a))
            hi.append(float(b))
        o.set_value(self.P_plo, lo)
        o.set_value(self.P_phi, hi)
        o.set_value(self.P_v0, float(v0))
        o.set_value(self.P_tref, float(tr.length / self.sx[0]))

        fingerprint = _fingerprint(tr)

        def start_from(lap: LapResult) -> tuple[np.ndarray, np.ndarray, bool]:
            """Set the start; return it and whether it is the last solution itself."""
            xg, ug, pg = _guess_arrays(veh, tr, lap, self.total_force)
            self.dis.set_guess(o, xg, ug)
            exact = False
            if self.warm:
                last = self._last
                if last is not None and lap.stats.get("solution_id") == last[0] \
                        and last[1] == fingerprint:
                    o.set_initial(o.x, last[2])  # the exact primal point and multipliers
                    o.set_initial(o.lam_g, last[3])
                    exact = True
                else:
                    o.set_initial(o.lam_g, np.zeros(o.ng))
            o.set_initial(self.p_var, np.clip(pg, lo, hi) / self.p_scale)
            return xg, ug, exact

        projected = False
        if self.energy is not None and not veh.driveline.load_point_shifting \
                and veh.motor is not None and "motor_force" in guess.channels \
                and guess.channels["motor_force"].size == tr.n:
            # a start that already meets the budgets: without its overlap of engine and
            # regeneration, which the block forbids (ocp.budget.lps_free_start)
            free_start = lps_free_start(guess, veh, self.closed)
            if meets_budgets(free_start, battery_budget, charge_sustaining, fuel_budget):
                guess, projected = free_start, True
        xg, ug, exact = start_from(guess)
        if self.energy is None:  # a re-solve from the last lap at fixed ratios: fast_resolve
            return self._solve_once(tr, t0, exact and lo == hi and self.fast_resolve)
        blk = self.energy
        rho = RHO_0
        iters = 0
        while True:
            blk.set_budget(battery_budget, charge_sustaining, fuel_budget, rho)
            blk.set_guess(guess, tr, xg, ug)
            res = self._solve_once(tr, t0)
            iters += max(int(res.stats["iterations"]), 0)
            leak = res.stats.get("lps_energy_j", math.nan)
            if blk.P_rho is None or not res.success or not leak > LPS_TOL_J:
                break
            if rho >= RHO_MAX:
                res = res.replace(
                    success=False, status="lps_leak",
                    message=(f"the engine still charges the battery through the motor "
                             f"({leak:.1f} J per lap, tolerance {LPS_TOL_J:g} J) at the "
                             f"largest penalty weight ({RHO_MAX:g}); the lap time is not "
                             "valid"), stats={"lps_spurious_lap_time_s": res.lap_time})
                break
            # the penalty was not exact at this weight: ten times more, from this lap
            rho *= 10.0
            guess = res
            xg, ug, _ = start_from(guess)
        return res.replace(stats={"lps_rho": rho if blk.P_rho is not None else math.nan,
                                  "lps_free_start": projected, "iterations": iters,
                                  "solve_time_s": time.perf_counter() - t0})

    def _solve_once(self, tr: Track, t0: float, resolve: bool = False) -> LapResult:
        """One Ipopt call from the values set (``resolve``: on the second instance first)."""
        veh = self.vehicle
        o = self.opti
        retry = None
        with _sigint_guard() as interrupted:
            try:
                args = self._args()
                out, stats = self._call(resolve, args)
                if resolve and not stats.get("success", False) and not interrupted:
                    # the re-solve instance failed: the cold one, from the same start
                    retry = str(stats.get("return_status", "unknown"))
                    first = int(stats.get("iter_count", 0))
                    resolve = False
                    out, stats = self._call(False, args)
                    stats = {**stats, "iter_count": first + int(stats.get("iter_count", 0))}
            except RuntimeError as exc:  # failed before Ipopt started
                out = None
                stats = {"return_status": f"solver_error: {str(exc).splitlines()[-1]}"}
        if interrupted:  # Ctrl-C: CasADi reports it as a failed solve; stop here
            raise KeyboardInterrupt
        ok = out is not None and all(np.all(np.isfinite(np.asarray(out[k])))
                                     for k in ("x", "lam_g"))
        if ok:  # the values below are read at Ipopt's last point
            o.set_initial(o.x, out["x"])
            o.set_initial(o.lam_g, out["lam_g"])

        def getv(expr: Any) -> Any:
            if not ok:
                raise ValueError("no finite solution values")
            return o.debug.value(expr, o.debug.initial())
        status = str(stats.get("return_status", "unknown"))
        sid = next(_SOLUTION_IDS)
        success = ok and bool(stats.get("success", False))
        iters = int(stats.get("iter_count", -1))
        t_solve = time.perf_counter() - t0
        res_stats = {"iterations": iters, "solve_time_s": t_solve,
                     "ipopt_time_s": float(stats.get("t_wall_total", math.nan)),
                     "build_time_s": self.build_time, "n_points": self.m,
                     "transcription": repr(self.transcription), "solution_id": sid,
                     "linear_solver": self.options.linear_solver,
                     "simple_bounds": self.simple_bounds, "warm_start": self.warm,
                     "spline_taylor": self.spline_taylor, "total_force": self.total_force,
                     "cap_rows": self.cap_rows, "fast_resolve": resolve}
        if retry is not None:  # the status of the failed re-solve (iterations: both runs)
            res_stats["fast_resolve_retry"] = retry
        try:
            # d(objective)/d(ratio) (s per unit ratio) from the ratio bounds' multipliers:
            # one row per ratio, its lower bound's then its upper bound's (equal bounds fix
            # the ratio, and only their difference is defined)
            res_stats["objective"] = float(getv(self.opti.f)) * float(tr.length / self.sx[0])
            lam = np.asarray(getv(self.ratio_dual), dtype=float).reshape(2, 2)
            res_stats["ratio_gradient"] = [float(g) * float(tr.length / self.sx[0])
                                           for g in lam[:, 0] - lam[:, 1]]
        except Exception:  # noqa: BLE001 - diagnostics only
            pass
        try:
            ch, params, lap = self._extract(getv, tr)
        except Exception as exc:  # noqa: BLE001 - values unusable (NaN) after a failure
            ch, params, lap = {}, {"final_drive": math.nan, "motor_ratio": math.nan}, math.nan
            status = f"{status} ({exc})"
            success = False
        msg = "optimal lap found" if success else (
            f"Ipopt did not converge: {status}; the lap time is not valid")
        res_stats["closed"] = self.closed
        if success and self.warm:
            self._last = (sid, _fingerprint(tr), np.asarray(getv(o.x)).ravel().copy(),
                          np.asarray(getv(o.lam_g)).ravel().copy())
        res = LapResult("ocp", success, status, msg, lap if success else math.nan, ch,
                        params, res_stats, track_name=tr.name, vehicle_name=veh.name)
        res = add_energy(res, veh)  # battery and fuel channels and totals (made here)
        if self.energy is not None and res.success:
            res = res.replace(stats={**self.energy.stats(getv),
                                     "lps_energy_j": lps_energy(res, self.closed)})
        return res

    def _extract(self, getv: Any, tr: Track) -> tuple[dict, dict, float]:
        x = np.atleast_2d(np.asarray(getv(self.dis.x_nodes)))
        u = np.atleast_2d(np.asarray(getv(self.dis.u_nodes)))
        p = np.asarray(getv(self.p)).ravel()
        dt = np.asarray(getv(self.dis.dt)).ravel()
        if self.total_force:  # the split of the lap's force (motor first)
            u = split_controls(self.vehicle, x, u, p)
        return lap_channels(self.report_model, self.vehicle, tr, x, u, p, dt)


def lap_channels(model: Any, veh: Vehicle, tr: Track, x: np.ndarray, u: np.ndarray,
                 p: np.ndarray, dt: np.ndarray) -> tuple[dict, dict, float]:
    """Return the channels, the ratios and the lap time of a solution at the nodes.

    Parameters
    ----------
    model : LapModel
        The problem's model (:func:`ocp.model.build_model`).
    veh : Vehicle
        The car.
    tr : Track
        The meshed track (``M`` nodes).
    x, u : ndarray
        States (3, M) and controls (nu, M) at the nodes, SI.
    p : ndarray
        Final drive and motor reduction (-).
    dt : ndarray
        Time per interval (s).

    Returns
    -------
    tuple
        ``(channels, params, lap_time)``; ValueError for non-finite values.
    """
    m = tr.n
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u)) and np.all(np.isfinite(dt))):
        raise ValueError("non-finite solution values")
    fd, mr = float(p[0]), float(p[1])
    v, n, xi = x
    e, fm, fb, c = u[:4]
    out = model.outputs.map(m)(x, u, ca.repmat(ca.DM(p), 1, m), tr.kappa.reshape(1, -1))
    fe, fx, fy, ell, ax = (np.asarray(a).ravel() for a in out)
    t = np.concatenate([[0.0], np.cumsum(dt)])[:m]
    lap = float(np.sum(dt))
    psi_c = tr.heading
    ch = {
        "s": tr.s.copy(), "t": t, "v": v, "ax": ax, "ay": v**2 * c, "kappa": c,
        "gear": ph.engine_gear(v, fd, veh), "engine_speed": ph.engine_speed(v, fd, veh),
        "motor_speed": ph.motor_speed(v, fd, mr, veh) if veh.motor else np.zeros(m),
        "engine_force": fe, "motor_force": fm, "brake_force": fb,
        "ellipse": ell, "n": n, "xi": xi,
        "x": tr.x - n * np.sin(psi_c), "y": tr.y + n * np.cos(psi_c), "psi": psi_c + xi,
        "battery_power": ph.motor_electrical_power(fm, v, veh),
        "fuel_power": ph.engine_fuel_power(fe, v, veh),
    }
    tot = fe + np.maximum(fm, 0.0)
    ch["engine_share"] = np.divide(fe, tot, out=np.zeros_like(fe), where=tot > 1e-9)
    ch["motor_share"] = np.divide(np.maximum(fm, 0.0), tot, out=np.zeros_like(fe),
                                  where=tot > 1e-9)
    return ch, {"final_drive": fd, "motor_ratio": mr}, lap


_SOLUTION_IDS = itertools.count(1)


def _fingerprint(tr: Track) -> bytes:
    """Bytes that tell one meshed track from another (its spacing, curvature, widths)."""
    return b"".join(np.ascontiguousarray(a, dtype=float).tobytes()
                    for a in (tr.ds, tr.kappa, tr.w_left, tr.w_right))


class _Interrupted:
    """Truth value of "SIGINT arrived during the guarded block"."""

    def __init__(self) -> None:
        self.flag = False

    def __bool__(self) -> bool:
        return self.flag


@contextlib.contextmanager
def _sigint_guard() -> Iterator[_Interrupted]:
    """Note a SIGINT during an Ipopt call (which CasADi reports as a failed solve).

    The previous handler still runs (Python's default raises ``KeyboardInterrupt``, which
    CasADi's interrupt check catches to stop Ipopt); the flag lets the caller raise it
    again instead of taking the stop for a failure. Outside the main thread, or where
    SIGINT is ignored (batch workers), nothing is changed.
    """
    flag = _Interrupted()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    prev = signal.getsignal(signal.SIGINT)
    if prev in (signal.SIG_IGN, None):
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        flag.flag = True
        if callable(prev):
            prev(signum, frame)
        else:  # SIG_DFL
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, prev)


def _resample_to(track: Track, m: int) -> Track:
    ds = track.length / (m if track.closed else m - 1)
    tr = track.resample(ds)
    if tr.n != m:  # rounding: force the count
        from dataclasses import replace

        s_new = np.linspace(0.0, track.length, m, endpoint=not track.closed)
        per = track.closed

        def f(a: np.ndarray) -> np.ndarray:
            if per:
                return np.interp(s_new, np.append(track.s, track.length), np.append(a, a[0]))
            return np.interp(s_new, track.s, a)
        tr = replace(track, s=s_new, kappa=f(track.kappa), w_left=f(track.w_left),
                     w_right=f(track.w_right), x=f(track.x), y=f(track.y))
    return tr


def taylor_derivatives(opti: Any, q_exprs: list[Any], q_full: list[Any]) -> dict[str, Any]:
    """Return Ipopt's derivative functions of an NLP built with a :class:`TaylorODE`.

    Each of ``q_exprs`` (the Taylor data the NLP's values use) is replaced by a symbol,
    and the derivatives are taken with the symbols held fixed: SX arithmetic, without the
    spline's call nodes. At evaluation the symbols take ``q_full`` at the point itself,
    where the polynomial's value, slope and curvature are the spline's, so these are the
    NLP's exact first and second derivatives.

    Parameters
    ----------
    opti : casadi.Opti
        The built problem (its ``x``, ``p``, ``f``, ``g``).
    q_exprs, q_full : list of MX
        :attr:`TaylorODE.q_exprs` and :attr:`TaylorODE.q_full_exprs`.

    Returns
    -------
    dict
        ``{"nlp_jac_g": ..., "nlp_hess_l": ...[, "nlp_grad_f": ...]}`` for the solver's
        ``cache`` option (CasADi compacts them with ``detect_simple_bounds``);
        ``nlp_grad_f`` only where the objective depends on the spline.
    """
    x, p = opti.x, opti.p
    qs = [ca.MX.sym(f"q{i}", q.sparsity()) for i, q in enumerate(q_exprs)]
    f_q, g_q = ca.graph_substitute([opti.f, opti.g], q_exprs, qs)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g_q.sparsity())
    hess = ca.triu(ca.hessian(lam_f * f_q + ca.dot(lam_g, g_q), x)[0])
    # name -> (the function of (x, p, q..., [lam_f, lam_g]), its output names, with lams)
    inner = {
        "nlp_jac_g": (ca.Function("taylor_jac_g", [x, p, *qs], [g_q, ca.jacobian(g_q, x)]),
                      ["g", "jac_g_x"], False),
        "nlp_hess_l": (ca.Function("taylor_hess_l", [x, p, *qs, lam_f, lam_g], [hess]),
                       ["triu_hess_gamma_x_x"], True),
    }
    if ca.depends_on(f_q, ca.vcat([ca.vec(q) for q in qs])):
        inner["nlp_grad_f"] = (ca.Function("taylor_grad_f", [x, p, *qs],
                                           [f_q, ca.gradient(f_q, x)]), ["f", "grad_f_x"],
                               False)
    q_of = ca.Function("taylor_q", [x, p], q_full).expand()
    xs, ps = ca.MX.sym("x", x.sparsity()), ca.MX.sym("p", p.sparsity())
    lams = [ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g_q.sparsity())]
    q = q_of.call([xs, ps])
    out = {}
    for name, (fun, names_out, with_lams) in inner.items():
        extra = lams if with_lams else []
        res = fun.expand().call([xs, ps, *q, *extra])
        out[name] = ca.Function(name, [xs, ps, *extra], res,
                                ["x", "p"] + (["lam_f", "lam_g"] if with_lams else []),
                                names_out)
    return out


def _guess_arrays(veh: Vehicle, tr: Track, guess: LapResult, total_force: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the initial guess on the problem's nodes from a lap result (QSS or OCP).

    States (3, M), controls (nu, M) and ratios (2,); with ``total_force`` the controls
    of the one-force model, ``(F_x, c[, w])``.
    """
    ch = guess.channels
    s = ch["s"]
    L = tr.length

    def at(name: str, default: float = 0.0) -> np.ndarray:
        if name not in ch:
            return np.full(tr.n, default)
        if tr.closed:
            return np.interp(tr.s, np.append(s, L), np.append(ch[name], ch[name][0]))
        return np.interp(tr.s, s, ch[name])

    fd = guess.params.get("final_drive", veh.driveline.final_drive)
    mr = guess.params.get("motor_ratio", veh.driveline.motor_ratio)
    v = np.maximum(at("v"), 0.5)
    if not tr.closed:
        v[0] = max(at("v")[0], 0.0)
    n = np.clip(at("n"), -tr.w_right, tr.w_left)
    xi = at("xi")
    fe_max = ph.engine_force_max(v, fd, veh)
    e = np.clip(np.divide(at("engine_force"), fe_max, out=np.zeros_like(v),
                          where=fe_max > 1e-9), 0.0, 1.0)
    c = at("kappa") if "kappa" in ch else tr.kappa
    xg = np.vstack([v, n, xi])
    ug = np.vstack([e, at("motor_force"), np.maximum(at("brake_force"), 0.0), c])
    fx = e * fe_max + ug[1] - ug[2]
    if n_controls(veh) == 5:  # the axle split: the capacity split of the guess's forces
        ug = np.vstack([ug, split_guess(veh, v, fx, veh.mass * v**2 * c)])
    if total_force:
        ug = np.vstack([fx, ug[3:]])
    return xg, ug, np.array([fd, mr], dtype=float)
