"""Transcriptions: how the lap ODE is discretised on the arc-length mesh.

A transcription knows nothing about cars. It receives the model's ``ode`` function, the
scaled variables' scales and the mesh (as Opti parameters), creates the decision
variables, adds the dynamics constraints vectorised over the whole mesh (one
``Function.map`` call per kind of point), and returns the lap-time expression and the
points where path constraints hold.

Registry: :data:`METHODS` (``"trapezoidal"``, ``"radau"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np


@dataclass
class Discretised:
    """What a transcription hands back to the problem builder.

    All matrices are CasADi MX, in SI units, one column per point.
    """

    x_nodes: Any  # (3, M) states at mesh nodes
    u_nodes: Any  # (nu, M) controls reported at mesh nodes (nu = len(su): 4 or 5)
    x_path: Any  # (3, P) states where path constraints hold
    u_path: Any  # (nu, P) controls where path constraints hold
    g_path: Any  # (G, P) model path constraints (<= 0)
    kappa_path: Any  # (1, P)
    wl_path: Any  # (1, P) left half width at those points
    wr_path: Any  # (1, P)
    dt: Any  # (1, N) time per interval (s)
    variables: list[tuple[Any, str]] = field(default_factory=list)  # (var, kind)
    set_guess: Any = None  # callable(opti, x_nodes (3,M), u_nodes (nu,M)) in scaled units
    fe_nodes: Any = None  # (1, M) engine force at the nodes, if the ODE is evaluated there


class Transcription:
    """Base class: subclasses implement :meth:`_discretise`."""

    name = "base"

    def discretise(self, opti: Any, ode: Any, n_intervals: int, closed: bool, sx: np.ndarray,
                   su: np.ndarray, p: Any, h: Any, kappa: Any, wl: Any, wr: Any) -> Discretised:
        """Create variables and dynamics constraints for the lap on ``opti``.

        Parameters
        ----------
        opti : casadi.Opti
            The problem under construction.
        ode : casadi.Function
            The model ODE ``(x, u, p, kappa) -> (dx, dphi, sdot, g, F_e)``.
        n_intervals : int
            Number of mesh intervals ``N``.
        closed : bool
            Periodic lap (``N`` nodes) or open (``N + 1`` nodes).
        sx, su : ndarray
            Scales of states and controls (SI value = scale * variable).
        p : MX
            Parameters of the ODE (final drive, motor reduction), SI.
        h : MX (1, N)
            Interval lengths (m).
        kappa, wl, wr : MX (1, M)
            Curvature (1/m) and half widths (m) at the nodes.
        """
        return self._discretise(opti, ode, n_intervals, closed, np.asarray(sx, float),
                                np.asarray(su, float), p, h, kappa, wl, wr)

    def _discretise(self, *args: Any) -> Discretised:  # pragma: no cover - abstract
        raise NotImplementedError


def _next(a: Any, closed: bool) -> Any:
    """Columns 1..M (open) or 1..M-1, 0 (closed)."""
    return ca.horzcat(a[:, 1:], a[:, 0]) if closed else a[:, 1:]


def _this(a: Any, closed: bool) -> Any:
    return a if closed else a[:, :-1]


class Trapezoidal(Transcription):
    """Trapezoidal collocation, controls at the nodes.

    The speed equation is integrated in energy form, ``v_{k+1}^2 - v_k^2 = h (g_k +
    g_{k+1})`` with ``g = d(v^2/2)/ds``, and the time per interval is ``2 h / (sdot_k +
    sdot_{k+1})``: the same update as the QSS kernel at zero width, and regular at
    ``v = 0``.
    """

    name = "trapezoidal"

    def __repr__(self) -> str:
        return "Trapezoidal()"

    def _discretise(self, opti: Any, ode: Any, n: int, closed: bool, sx: np.ndarray,
                    su: np.ndarray, p: Any, h: Any, kappa: Any, wl: Any,
                    wr: Any) -> Discretised:
        m = n if closed else n + 1
        xs = opti.variable(3, m)
        us = opti.variable(su.size, m)
        x = ca.diag(sx) @ xs
        u = ca.diag(su) @ us
        f = ode.map(m)
        _, dphi, sdot, g, fe = f(x, u, ca.repmat(p, 1, m), kappa)
        phi = ca.vertcat(0.5 * x[0, :] ** 2, x[1, :], x[2, :])
        d = _next(phi, closed) - _this(phi, closed) - 0.5 * ca.repmat(h, 3, 1) * (
            _this(dphi, closed) + _next(dphi, closed))
        scale = ca.DM([1.0 / sx[0] ** 2, 1.0 / sx[1], 1.0 / sx[2]])
        opti.subject_to(ca.vec(ca.diag(scale) @ d) == 0)
        dt = 2.0 * h / (_this(sdot, closed) + _next(sdot, closed))

        def set_guess(o: Any, xg: np.ndarray, ug: np.ndarray) -> None:
            o.set_initial(xs, xg / sx[:, None])
            o.set_initial(us, ug / su[:, None])

        return Discretised(x, u, x, u, g, kappa, wl, wr, dt,
                           [(xs, "x"), (us, "u")], set_guess, fe)


class Radau(Transcription):
    """Radau IIA collocation of a given degree, controls at the collocation points.

    Parameters
    ----------
    degree : int
        Collocation points per interval (1 is implicit Euler; 3 is fifth order for
        smooth problems).
    """

    name = "radau"

    def __init__(self, degree: int = 3):
        if int(degree) != degree or degree < 1 or degree > 9:
            raise ValueError(f"degree must be an integer 1..9, got {degree!r}")
        self.degree = int(degree)
        tau = np.array([0.0] + list(ca.collocation_points(self.degree, "radau")))
        d = self.degree
        self.tau = tau
        self.C = np.zeros((d + 1, d + 1))  # C[r, j] = dL_r/dtau at tau_j
        self.B = np.zeros(d + 1)  # quadrature weights
        for r in range(d + 1):
            coeff = np.poly1d([1.0])
            for q in range(d + 1):
                if q != r:
                    coeff *= np.poly1d([1.0, -tau[q]]) / (tau[r] - tau[q])
            der = np.polyder(coeff)
            for j in range(d + 1):
                self.C[r, j] = der(tau[j])
            integ = np.polyint(coeff)
            self.B[r] = integ(1.0) - integ(0.0)

    def __repr__(self) -> str:
        return f"Radau(degree={self.degree})"

    def _discretise(self, opti: Any, ode: Any, n: int, closed: bool, sx: np.ndarray,
                    su: np.ndarray, p: Any, h: Any, kappa: Any, wl: Any,
                    wr: Any) -> Discretised:
        d = self.degree
        m = n if closed else n + 1
        xs = opti.variable(3, m)
        xcs = [opti.variable(3, n) for _ in range(d)]
        ucs = [opti.variable(su.size, n) for _ in range(d)]
        x = ca.diag(sx) @ xs
        xc = [ca.diag(sx) @ v for v in xcs]
        uc = [ca.diag(su) @ v for v in ucs]
        k0, k1 = _this(kappa, closed), _next(kappa, closed)
        kc = [k0 + self.tau[j + 1] * (k1 - k0) for j in range(d)]
        wlc = [_this(wl, closed) + self.tau[j + 1] * (_next(wl, closed) - _this(wl, closed))
               for j in range(d)]
        wrc = [_this(wr, closed) + self.tau[j + 1] * (_next(wr, closed) - _this(wr, closed))
               for j in range(d)]
        f = ode.map(n * d)
        xall, uall, kall = ca.horzcat(*xc), ca.horzcat(*uc), ca.horzcat(*kc)
        dx, _, sdot, g, _ = f(xall, uall, ca.repmat(p, 1, n * d), kall)
        x0 = _this(x, closed)
        scale = ca.DM(1.0 / sx)
        for j in range(1, d + 1):
            poly = self.C[0, j] * x0
            for r in range(1, d + 1):
                poly = poly + self.C[r, j] * xc[r - 1]
            fj = dx[:, (j - 1) * n:j * n]
            opti.subject_to(ca.vec(ca.diag(scale) @ (poly - ca.repmat(h, 3, 1) * fj)) == 0)
        # continuity: Radau's last point is the interval end
        opti.subject_to(ca.vec(ca.diag(scale) @ (_next(x, closed) - xc[-1])) == 0)
        inv = 1.0 / sdot
        dt = 0
        for j in range(1, d + 1):
            dt = dt + self.B[j] * inv[:, (j - 1) * n:j * n]
        dt = h * dt
        # controls reported at node k+1 = last collocation point of interval k
        u_last = uc[-1]
        u_nodes = ca.horzcat(u_last[:, -1], u_last[:, :-1]) if closed else \
            ca.horzcat(uc[0][:, 0], u_last)
        tau = self.tau

        def set_guess(o: Any, xg: np.ndarray, ug: np.ndarray) -> None:
            o.set_initial(xs, xg / sx[:, None])
            xg0 = xg if closed else xg[:, :-1]
            ug0 = ug if closed else ug[:, :-1]
            xg1 = np.roll(xg, -1, axis=1) if closed else xg[:, 1:]
            ug1 = np.roll(ug, -1, axis=1) if closed else ug[:, 1:]
            for j in range(d):
                t = tau[j + 1]
                o.set_initial(xcs[j], ((1 - t) * xg0 + t * xg1) / sx[:, None])
                o.set_initial(ucs[j], ((1 - t) * ug0 + t * ug1) / su[:, None])

        return Discretised(x, u_nodes, xall, uall, g, kall, ca.horzcat(*wlc),
                           ca.horzcat(*wrc), dt, [], set_guess)


METHODS: dict[str, type[Transcription]] = {"trapezoidal": Trapezoidal, "radau": Radau}


def make_transcription(spec: str | Transcription) -> Transcription:
    """Return a transcription from a name (``"radau"``, ``"radau3"``) or an instance.

    Parameters
    ----------
    spec : str or Transcription
        A name in :data:`METHODS` (``"radauN"`` for degree N) or an instance.

    Returns
    -------
    Transcription
    """
    if isinstance(spec, Transcription):
        return spec
    name = str(spec).lower()
    if name.startswith("radau") and name[5:].isdigit():
        return Radau(int(name[5:]))
    if name not in METHODS:
        raise ValueError(f"unknown transcription {spec!r}; expected one of "
                         f"{', '.join(METHODS)} (or radauN)")
    return METHODS[name]()
