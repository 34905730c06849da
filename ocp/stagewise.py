"""The trapezoidal lap OCP laid out stage by stage, for fatrop (and Ipopt on the same NLP).

fatrop (the Riccati-based interior-point solver in CasADi's wheel) needs the NLP in
the form of a discrete-time OCP:

* variables ordered stage by stage, ``X_0, U_0, X_1, U_1, ..., X_N``;
* per stage the gap-closing rows ``X_{k+1} - F(X_k, U_k) = 0`` (coefficient exactly +1
  on ``X_{k+1}``), then that stage's path constraints in ``(X_k, U_k)`` only;
* a Lagrangian Hessian that is block-diagonal by stage (fatrop's CasADi interface keeps
  only the stage blocks of the Hessian).

Our trapezoidal scheme (:class:`~ocp.transcription.Trapezoidal`: the same update as the
QSS kernel at zero width) is implicit in ``x_{k+1}`` and ``u_{k+1}``, its lap time
``2 h / (sdot_k + sdot_{k+1})`` and its smoothing ``(u_{k+1} - u_k)^2`` couple
neighbouring nodes, the closed lap's periodicity couples the last node to the first, and
the ratios are global. The lift used here keeps the **same discretisation** and makes
every coupling stage-local:

* stage state ``X_k = (z_k, c_k, p_k)``: the node's states and controls
  ``z_k = (x_k, u_k)``, on a closed lap a copy ``c_k`` of ``z_0`` carried along
  (``c_{k+1} = c_k``), and the (scaled) ratios ``p_{k+1} = p_k``;
* stage control ``U_k = z_{k+1}``: the next node's states and controls, so the dynamics
  are linear (``X_{k+1} = (U_k, c_k, p_k)``) and the trapezoid, the interval's time and
  its smoothing are functions of stage ``k`` alone (path equalities and stage cost);
* closed lap: ``c_0 = z_0`` in stage 0, and the last node is the terminal stage (no
  control), its interval ending at the copy ``c`` of node 0.

All variables are the scaled ones of :class:`~ocp.problem.OCPProblem` (same scales, same
constraint scaling, same objective), and simple bounds are variable bounds. The energy
block is not available here.

The controls follow ``SolverOptions.total_force``: with one longitudinal force per node
(``total_force=True``, or the default ``None``) fatrop converges to Ipopt's lap; on the
split model (``total_force=False``) fatrop 1.1.8 stops with ``StopAtTinyStep`` at Ipopt's
tolerance.

An experiment, not a route of :func:`ocp.solve`: its build is about 4x Ipopt's and its
functions cost about twice :class:`~ocp.problem.OCPProblem`'s, so a fixed first call is
slower than Ipopt's (docs/ocp_speed.md, sessions 7 and 13; ``benchmarks/fatrop_bench.py``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from hybridlap.energy import add_energy
from hybridlap.params import G, Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from .model import build_model, cap_inverse, control_scales, split_controls, split_tie_break
from .problem import (
    RATIO_SCALE,
    V_SCALE,
    SolverOptions,
    _guess_arrays,
    _resample_to,
    _sigint_guard,
    lap_channels,
)

SOLVERS = ("fatrop", "ipopt")
#: fatrop's return flags (its ``IpSolverReturnFlag``), as CasADi reports them in
#: ``stats()["fatrop"]["return_flag"]``
FATROP_FLAGS = ("Success", "MaxIterExceeded", "StopAtTinyStep", "StopAtAcceptablePoint",
                "LocalInfeasibility", "FeasiblePointFound", "DivergingIterates",
                "ErrorInStepComputation", "InvalidOption", "InternalError", "Unknown")


class StagewiseProblem:
    """The trapezoidal lap NLP in stage-wise form, solved by fatrop or Ipopt.

    Parameters
    ----------
    vehicle : Vehicle
        The car (its ratios are set at each solve).
    n_points : int
        Mesh nodes.
    closed : bool
        Periodic flying lap, or an open lap from a start speed.
    options : SolverOptions, optional
        Tolerance, iteration cap, smoothing, verbosity (for Ipopt: all its options).
    solver : str
        ``"fatrop"`` (default) or ``"ipopt"`` on this same NLP (for comparisons).
    fatrop_options : dict, optional
        Further fatrop options by name (``mu_init``, ``tol_acceptable``, ...); they
        override the ones taken from ``options``.
    """

    def __init__(self, vehicle: Vehicle, n_points: int, closed: bool,
                 options: SolverOptions | None = None, solver: str = "fatrop",
                 fatrop_options: dict[str, Any] | None = None):
        t0 = time.perf_counter()
        self.vehicle = vehicle
        self.closed = bool(closed)
        self.m = int(n_points)
        self.n = self.m if self.closed else self.m - 1
        self.options = options or SolverOptions()
        self.solver = solver
        self.fatrop_options = dict(fatrop_options or {})
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        self.total_force = self.options.uses("total_force")
        self.model = build_model(vehicle, self.options.spline_pieces,
                                 total_force=self.total_force,
                                 cap_rows=self.options.uses("cap_rows"))
        self.report_model = build_model(vehicle, self.options.spline_pieces) \
            if self.total_force else self.model
        mg = vehicle.mass * G
        nu = self.model.n_controls
        self.nu = nu
        self.sx = np.array([V_SCALE, 1.0, 0.2])
        self.su = control_scales(vehicle, self.total_force)
        self.p_scale = np.array(RATIO_SCALE)
        nz = 3 + nu
        self.nz = nz
        nc = nz if self.closed else 0
        nxs = nz + nc + 2  # stage state: z, copy of z_0 (closed), ratios
        self.nxs, self.nus = nxs, nz
        N = self.n
        self.N = N
        ode = self.model.ode
        sx, su = self.sx, self.su
        ps_scale = ca.DM(self.p_scale)

        # ---- one stage, symbolically (SX): X, U, stage parameters q
        X = ca.SX.sym("X", nxs)
        U = ca.SX.sym("U", nz)
        q = ca.SX.sym("q", 5)  # kappa_k, kappa_{k+1}, h_k, tref, 1/L (model.CAP_APPROACH)
        zk, zn, ps = X[:nz], U, X[nz + nc:]
        p = ca.vertcat(ps_scale * ps, q[4])

        def node(z: Any, kappa: Any) -> tuple[Any, ...]:
            x = ca.DM(sx) * z[:3]
            u = ca.DM(su) * z[3:]
            _, dphi, sdot, g, _ = ode(x, u, p, kappa)
            phi = ca.vertcat(0.5 * x[0] ** 2, x[1], x[2])
            return x, u, phi, dphi, sdot, g

        xk, uk, phik, dphik, sdotk, gk = node(zk, q[0])
        _, _, phin, dphin, sdotn, _ = node(zn, q[1])
        h = q[2]
        trap = ca.DM([1.0 / sx[0] ** 2, 1.0 / sx[1], 1.0 / sx[2]]) * (
            phin - phik - 0.5 * h * (dphik + dphin))
        dt = 2.0 * h / (sdotk + sdotn)
        w = self.options.smoothing
        dus = zn[3:] - zk[3:]  # scaled control changes: e, F_m/mg, F_b/mg, c/0.05[, w]
        node_reg = self._node_reg(zk, mg)
        cost = dt / q[3] + w * ca.sumsqr(dus) / N + node_reg
        dyn_next = ca.vertcat(U, X[nz:])  # X_{k+1} = F(X_k, U_k), linear
        stage = ca.Function("stage", [X, U, q], [dyn_next, ca.vertcat(trap, gk), cost])
        dtf = ca.Function("stage_dt", [X, U, q], [dt])
        self._dtf = dtf
        ng_model = gk.numel()
        self.ng_model = ng_model
        # the last node is the terminal stage (no control): closed, its interval ends at
        # the copy of node 0 (so no stage carries more equalities than controls); open,
        # the last node's path constraints
        XT = ca.SX.sym("XT", nxs)
        qT = ca.SX.sym("qT", 5)
        pT = ca.vertcat(ps_scale * XT[nz + nc:], qT[4])
        if self.closed:
            _, term_g, term_cost = stage(XT, XT[nz:nz + nc], qT)
        else:
            xT = ca.DM(sx) * XT[:3]
            uT = ca.DM(su) * XT[3:nz]
            term_g = ode(xT, uT, pT, qT[0])[3]
            term_cost = self._node_reg(XT[:nz], mg)
        term = ca.Function("terminal", [XT, qT], [term_g, term_cost])

        # ---- the whole NLP (MX), variables stage by stage: K stages with controls
        K = self.m - 1
        self.K = K
        nw = K * (nxs + nz) + nxs
        W = ca.MX.sym("w", nw)
        self.nw = nw
        body = ca.reshape(W[:K * (nxs + nz)], nxs + nz, K)
        Xs, Us = body[:nxs, :], body[nxs:, :]
        XN = W[K * (nxs + nz):]
        Xnext = ca.horzcat(Xs[:, 1:], XN)
        # parameters: kappa at nodes 0..N (closed: kappa_N = kappa_0), h (N), tref, 1/L
        P = ca.MX.sym("P", 2 * N + 3)
        kap = P[:N + 1].T
        hh = P[N + 1:2 * N + 1].T
        tref = P[2 * N + 1]
        cap = P[2 * N + 2]
        Q = ca.vertcat(kap[:, :N], kap[:, 1:], hh, ca.repmat(tref, 1, N),
                       ca.repmat(cap, 1, N))  # per interval
        F, PATH, COST = stage.map(K)(Xs, Us, Q[:, :K])
        DYN = Xnext - F
        rows = [DYN[:, 0], PATH[:, 0]]
        if self.closed:  # stage 0: c_0 = z_0
            rows.append(Xs[nz:nz + nc, 0] - Xs[:nz, 0])
        rows.append(ca.vec(ca.vertcat(DYN[:, 1:], PATH[:, 1:])))
        gT, cT = term(XN, Q[:, N - 1] if self.closed else ca.vertcat(kap[:, N], 0, 0, 0, cap))
        rows.append(gT)
        g = ca.vertcat(*rows)
        f = ca.sum2(COST) + cT
        self._W, self._P = W, P
        ng0 = 3 + ng_model + nc
        ngk = 3 + ng_model
        ngN = int(gT.numel())
        self.structure = {"N": K, "nx": [nxs] * (K + 1), "nu": [nz] * K + [0],
                          "ng": [ng0] + [ngk] * (K - 1) + [ngN]}
        # constraint bounds: dynamics and trapezoid 0, model rows <= 0, copies 0
        lbg, ubg = [], []
        for k in range(K):
            lbg += [0.0] * nxs + [0.0] * 3 + [-math.inf] * ng_model
            ubg += [0.0] * nxs + [0.0] * 3 + [0.0] * ng_model
            if k == 0 and self.closed:
                lbg += [0.0] * nc
                ubg += [0.0] * nc
        if self.closed:
            lbg += [0.0] * 3 + [-math.inf] * ng_model
            ubg += [0.0] * 3 + [0.0] * ng_model
        else:
            lbg += [-math.inf] * ngN
            ubg += [0.0] * ngN
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        assert self.lbg.size == g.numel()
        self._term_dt = ca.Function("term_dt", [XT, qT], [dtf(XT, XT[nz:nz + nc], qT)]) \
            if self.closed else None
        nlp = {"x": W, "p": P, "f": f, "g": g}
        self._nlp = nlp
        self.solver_fn = self._make_solver(nlp)
        self._gfun = ca.Function("g", [W, P], [g])
        self.build_time = time.perf_counter() - t0

    def _node_reg(self, z: Any, mg: float) -> Any:
        """Per-node terms of the objective: brakes after regeneration, no LPS charging."""
        veh = self.vehicle
        if self.total_force:  # no split in the NLP (ocp.model.split_forces after it)
            return 0.0 * z[0]
        e, fm_s, fb_s = z[3], z[4], z[5]
        reg = 1e-4 * fb_s / self.n
        if veh.motor is not None and not veh.driveline.load_point_shifting:
            w_tb, per_node = split_tie_break(self.options.split_tie_break, e, fm_s)
            reg = reg + w_tb * per_node / self.n
        return reg

    def _make_solver(self, nlp: dict) -> Any:
        o = self.options
        if self.solver == "fatrop":
            fo = {"tol": o.tol, "tol_acceptable": o.acceptable_tol,
                  "max_iter": o.max_iter, "print_level": 5 if o.verbose else 0}
            fo.update(self.fatrop_options)
            opts = {"structure_detection": "manual", **self.structure,
                    "expand": bool(o.expand), "print_time": bool(o.verbose),
                    "fatrop": fo}
            return ca.nlpsol("fatrop_lap", "fatrop", nlp, opts)
        opts = o.casadi(False)
        opts.pop("detect_simple_bounds", None)
        if o.warm_start is None:  # "where it helps" means OCPProblem; no multipliers here
            opts.pop("ipopt.warm_start_init_point", None)
        return ca.nlpsol("ipopt_lap", "ipopt", nlp, opts)

    # ------------------------------------------------------------------ bounds, guess
    def _bounds(self, tr: Track, lo: list[float], hi: list[float],
                v0: float) -> tuple[np.ndarray, np.ndarray]:
        veh = self.vehicle
        nxs, nz = self.nxs, self.nz
        half = 0.5 * veh.width
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        nodes = self.m  # every node is one stage's state
        for k in range(nodes):
            o = k * (nxs + nz)
            lbx[o + 0] = 0.0  # v >= 0
            lbx[o + 1] = (half - tr.w_right[k]) / self.sx[1]
            ubx[o + 1] = (tr.w_left[k] - half) / self.sx[1]
            lbx[o + 2], ubx[o + 2] = -1.2 / self.sx[2], 1.2 / self.sx[2]
            if self.total_force:  # longitudinal force / mg: the friction brakes' bound
                lbx[o + 3] = -4.0 * veh.tyre.mu_x
            else:
                lbx[o + 3], ubx[o + 3] = 0.0, 1.0  # engine fraction
                lbx[o + 5], ubx[o + 5] = 0.0, 4.0 * veh.tyre.mu_x  # brake force / mg
        lbx[nz + (nz if self.closed else 0):nxs] = np.asarray(lo) / self.p_scale
        ubx[nz + (nz if self.closed else 0):nxs] = np.asarray(hi) / self.p_scale
        if not self.closed:
            lbx[0] = ubx[0] = float(v0) / self.sx[0]
        return lbx, ubx

    def _guess(self, xg: np.ndarray, ug: np.ndarray, pg: np.ndarray) -> np.ndarray:
        K, nxs, nz = self.K, self.nxs, self.nz
        zs = np.vstack([xg / self.sx[:, None], ug / self.su[:, None]])  # (nz, M)
        w0 = np.zeros(self.nw)
        ps = pg / self.p_scale
        for k in range(K + 1):
            o = k * (nxs + nz)
            w0[o:o + nz] = zs[:, k]
            if self.closed:
                w0[o + nz:o + 2 * nz] = zs[:, 0]
            w0[o + nxs - 2:o + nxs] = ps
            if k < K:
                w0[o + nxs:o + nxs + nz] = zs[:, k + 1]
        return w0

    def _params(self, tr: Track) -> np.ndarray:
        kap = tr.kappa
        kapN = np.append(kap, kap[0]) if self.closed else kap
        return np.concatenate([kapN, tr.ds[:self.N], [tr.length / self.sx[0]],
                               [cap_inverse(tr.ds[:self.N])]])

    # ------------------------------------------------------------------ solving
    def solve(self, track: Track, final_drive: float | tuple[float, float],
              motor_ratio: float | tuple[float, float], guess: LapResult,
              v0: float = 0.0, **budgets: Any) -> LapResult:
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
        **budgets
            Energy budgets: not available on this problem (ValueError if one is set).

        Returns
        -------
        LapResult
            ``success`` False (NaN lap), with the solver's status, if it did not converge.
        """
        if any(v not in (None, False) for v in budgets.values()):
            raise ValueError("energy budgets need the Ipopt problem (OCPProblem, energy=True)")
        t0 = time.perf_counter()
        tr = track if track.n == self.m else _resample_to(track, self.m)
        if tr.closed != self.closed:
            raise ValueError("track closed flag does not match the problem")
        lo, hi = [], []
        for val in (final_drive, motor_ratio):
            a, b = (val, val) if np.isscalar(val) else val
            lo.append(float(a))
            hi.append(float(b))
        xg, ug, pg = _guess_arrays(self.vehicle, tr, guess, self.total_force)
        pg = np.clip(pg, lo, hi)
        lbx, ubx = self._bounds(tr, lo, hi, v0)
        w0 = np.clip(self._guess(xg, ug, pg), lbx, ubx)
        P = self._params(tr)
        c0 = time.process_time()
        try:
            with _sigint_guard() as interrupted:
                out = self.solver_fn(x0=w0, p=P, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
            stats = self.solver_fn.stats()
            ok = True
        except RuntimeError as exc:
            if interrupted:
                raise KeyboardInterrupt from None
            stats = {"return_status": f"solver_error: {str(exc).splitlines()[-1]}"}
            out = None
            ok = False
        if interrupted:
            raise KeyboardInterrupt
        cpu = time.process_time() - c0
        status = str(stats.get("return_status", "unknown"))
        flag = stats.get("fatrop", {}).get("return_flag") if self.solver == "fatrop" else None
        if flag is not None:  # fatrop's own flag by name (CasADi's status is a number)
            status = FATROP_FLAGS[flag] if 0 <= int(flag) < len(FATROP_FLAGS) else status
        success = ok and bool(stats.get("success", False))
        iters = int(stats.get("iter_count", -1))
        res_stats: dict[str, Any] = {
            "iterations": iters, "solve_time_s": time.perf_counter() - t0,
            "solver_cpu_s": cpu, "build_time_s": self.build_time, "n_points": self.m,
            "transcription": "Trapezoidal(stagewise)", "solver": self.solver,
            "closed": self.closed, "linear_solver": "riccati" if self.solver == "fatrop"
            else self.options.linear_solver}
        ft = stats.get("fatrop", {})
        for k in ("compute_sd_time", "eval_hess_time", "eval_jac_time", "time_total"):
            if k in ft:  # fatrop's own timers (s): search direction (Riccati), evaluations
                res_stats[f"fatrop_{k.removesuffix('_time')}_s"] = float(ft[k])
        ch: dict[str, np.ndarray] = {}
        params = {"final_drive": math.nan, "motor_ratio": math.nan}
        lap = math.nan
        if out is not None:
            try:
                wopt = np.asarray(out["x"]).ravel()
                res_stats["objective"] = float(out["f"]) * float(tr.length / self.sx[0])
                x, u, p, dt = self._unpack(wopt, P)
                if self.total_force:
                    u = split_controls(self.vehicle, x, u, p)
                ch, params, lap = lap_channels(self.report_model, self.vehicle, tr, x, u, p,
                                               dt)
                if not success:  # diagnostics only: where the solver stopped
                    res_stats["unconverged_lap_time_s"] = lap
                gv = np.asarray(self._gfun(wopt, P)).ravel()
                viol = max(float(np.max(np.maximum(self.lbg - gv, 0.0))),
                           float(np.max(np.maximum(gv - self.ubg, 0.0))),
                           float(np.max(np.maximum(lbx - wopt, 0.0))),
                           float(np.max(np.maximum(wopt - ubx, 0.0))))
                res_stats["max_violation"] = viol
            except Exception as exc:  # noqa: BLE001 - values unusable (NaN) after a failure
                status = f"{status} ({exc})"
                success = False
        msg = "optimal lap found" if success else (
            f"{self.solver} did not converge: {status}; the lap time is not valid")
        res = LapResult("ocp", success, status, msg, lap if success else math.nan, ch,
                        params, res_stats, track_name=tr.name,
                        vehicle_name=self.vehicle.name)
        return add_energy(res, self.vehicle)

    def _unpack(self, w: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray, np.ndarray]:
        """Node states (3, M), controls (nu, M), ratios (2,) and interval times (N,)."""
        K, N, nxs, nz = self.K, self.N, self.nxs, self.nz
        body = w[:K * (nxs + nz)].reshape(K, nxs + nz).T
        XN = w[K * (nxs + nz):]
        Z = np.hstack([body[:nz, :], XN[:nz, None]])
        x = Z[:3] * self.sx[:, None]
        u = Z[3:] * self.su[:, None]
        p = XN[nxs - 2:] * self.p_scale
        Q = np.vstack([P[:N], P[1:N + 1], P[N + 1:2 * N + 1], np.full(N, P[2 * N + 1]),
                       np.full(N, P[2 * N + 2])])
        dt = np.asarray(self._dtf.map(K)(body[:nxs, :], body[nxs:, :], Q[:, :K])).ravel()
        if self.closed:
            dt = np.append(dt, float(self._term_dt(XN, Q[:, N - 1])))
        return x, u, p, dt
