"""Closed-loop lap: the LQI servo drives the nonlinear single-track model round the lap.

The simulated state is the model's ``(s, vx, n, n_dot, xi, r)`` plus the steering
actuator ``delta_f`` and the two integral states ``(z_vx, z_n)``. The controller runs
continuously inside the right-hand side:

1. **Reference** at the car's progress ``s`` (not at the time: the lap time is free):
   speed, lateral offset and its rate, body heading and yaw rate, plus feed-forward of
   the reference's longitudinal force (``m a_x + R(v)``, plus the drag of the steered
   front tyre) and steady-state steer ``kappa_path (L + K v^2)``. The body-heading
   reference is the path heading minus the steady-state sideslip.
2. **Feedback** ``(F_x, delta_f) = ff - K(vx) [e; z]`` with the scheduled LQI gain
   (:class:`servo.lqi.GainSchedule`).
3. **Allocation** of ``F_x`` to ``(T_e, T_m, F_b)`` (:mod:`servo.allocation`); the steer
   command is clipped at ``max_steer`` and followed by a first-order actuator with time
   constant ``steer_tau`` and the rate limit ``max_steer_rate``.
4. **Anti-windup**: an integrator stops while an actuator it drives is limited and its
   error would push that actuator further into the limit (conditional integration).

The lap is integrated with :func:`scipy.integrate.solve_ivp` (``RK45`` by default, with
``max_step``) until ``s`` reaches the lap length (a terminal event); events also stop a
car that stalls or leaves the track by more than ``off_track`` metres.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from hybridlap.chassis import SingleTrack
from hybridlap.errors import InputError
from hybridlap.params import Vehicle
from hybridlap.result import LapResult
from hybridlap.track import Track

from .allocation import SPLITS, axle_capacity
from .lqi import GainSchedule, Weights
from .reference import Reference, reference_from_result

#: recorded channels: name -> (unit, meaning)
SERVO_CHANNELS: dict[str, tuple[str, str]] = {
    "t": ("s", "time"),
    "s": ("m", "progress along the centreline"),
    "vx": ("m/s", "longitudinal speed"),
    "n": ("m", "lateral offset, positive left"),
    "n_dot": ("m/s", "lateral offset rate"),
    "xi": ("rad", "body heading relative to the centreline"),
    "r": ("rad/s", "yaw rate"),
    "psi": ("rad", "body yaw angle"),
    "vy": ("m/s", "body lateral speed"),
    "v_ref": ("m/s", "reference speed at s"),
    "n_ref": ("m", "reference lateral offset at s"),
    "xi_ref": ("rad", "reference body heading relative to the centreline at s"),
    "psi_ref": ("rad", "reference body yaw at s (path heading minus steady sideslip)"),
    "psi_path_ref": ("rad", "reference path heading psi_des at s"),
    "e_v": ("m/s", "speed error vx - v_ref"),
    "e_n": ("m", "lateral offset error n - n_ref"),
    "e_psi": ("rad", "yaw error psi - psi_ref"),
    "T_e": ("N*m", "engine torque at the crank"),
    "T_m": ("N*m", "motor torque at the shaft (<0: regeneration)"),
    "F_b": ("N", "friction brake force at the wheels"),
    "delta_f": ("rad", "front road-wheel steer"),
    "delta_cmd": ("rad", "steer command"),
    "F_x_cmd": ("N", "longitudinal force demanded by the controller"),
    "F_x": ("N", "longitudinal force allocated"),
    "limited": ("-", "+1 drive limit, -1 braking limit, 0 none"),
    "gear": ("-", "engine gear in use"),
    "engine_force": ("N", "engine force at the wheels"),
    "motor_force": ("N", "motor force at the wheels"),
    "ellipse_f": ("-", "front axle friction-ellipse use"),
    "ellipse_r": ("-", "rear axle friction-ellipse use"),
    "ellipse": ("-", "larger of the two axles' ellipse use"),
    "z_v": ("m", "integral of the speed error"),
    "z_n": ("m*s", "integral of the lateral offset error"),
    "edge_margin": ("m", "distance from the car's side to the nearer track edge"),
}


@dataclass(frozen=True)
class ServoOptions:
    """Options of the closed-loop simulation.

    Attributes
    ----------
    weights : Weights
        LQI weights.
    n_gains : int
        Number of speeds in the gain schedule (spread over the reference's speeds).
    split : str
        Drive split rule (:data:`servo.allocation.SPLITS`).
    steer_tau : float
        Steering actuator time constant (s).
    friction_use : float
        Fraction of the friction ellipse the allocation may plan with (-).
    slip_limit : float
        Steer no further than this multiple of the front tyre's peak slip angle
        ``mu_y Fz_f / cf`` (-); 0 turns the limiter off (only the rack limit remains).
    preview : float
        Preview time (s): the steer feed-forward is taken ``preview * vx`` ahead, to
        make up for the yaw and actuator lag at curvature changes.
    anti_windup : bool
        Conditional integration while an actuator is limited.
    integral : bool
        Integral action on (speed, lateral offset); False gives a plain LQR (for tests).
    feedforward : bool
        Feed-forward of the reference's force and steer.
    method : str
        ``solve_ivp`` method, or ``"rk4"`` for a fixed-step RK4 at ``max_step``.
    max_step : float
        Largest time step (s).
    rtol, atol : float
        ``solve_ivp`` tolerances.
    off_track : float
        Stop when the car is this far (m) beyond a track edge.
    v_min : float
        Lowest speed the servo starts from (m/s; a standing-start reference is joined
        where it reaches it); a car slower than half of it has stalled.
    force_offset : float
        A constant longitudinal force (N) added to the plant and unknown to the
        controller (a mis-modelled drag or a grade): what integral action removes.
    lateral_force_offset : float
        A constant body lateral force (N) at the centre of gravity, unknown to the
        controller (a crosswind or a banked road).
    governor_band : float
        Width of the speed governor below the motor's mechanical limit, as a fraction
        of it (-, :meth:`hybridlap.chassis.SingleTrack.governor`): the drive falls from
        full to zero over it. Narrower holds the car closer to the cap (a reference at
        the cap loses about half the band there) at the cost of a stiffer loop.
    """

    weights: Weights = field(default_factory=Weights)
    n_gains: int = 6
    split: str = "proportional"
    steer_tau: float = 0.02
    friction_use: float = 1.0
    slip_limit: float = 1.0
    preview: float = 0.1
    anti_windup: bool = True
    integral: bool = True
    feedforward: bool = True
    method: str = "RK45"
    max_step: float = 0.02
    rtol: float = 1e-5
    atol: float = 1e-7
    off_track: float = 5.0
    v_min: float = 1.0
    force_offset: float = 0.0
    lateral_force_offset: float = 0.0
    governor_band: float = 5e-3


@dataclass
class ServoResult:
    """Result of a closed-loop lap.

    Attributes
    ----------
    success : bool
        Whether the car completed the lap.
    status, message : str
        ``"ok"``, ``"stalled"``, ``"off_track"``, ``"timeout"`` or the integrator's
        failure, and an explanation.
    lap_time : float
        Closed-loop lap time (s); NaN unless ``success``.
    reference_lap_time : float
        The reference's lap time (s).
    channels : dict of ndarray
        Time histories (see :data:`SERVO_CHANNELS`).
    stats : dict
        Largest errors, actuator and friction use, run time, evaluations.
    """

    success: bool
    status: str
    message: str
    lap_time: float
    reference_lap_time: float
    channels: dict[str, np.ndarray]
    stats: dict[str, Any]

    @property
    def time_lost(self) -> float:
        """Lap time lost to tracking (s): closed loop minus reference."""
        return self.lap_time - self.reference_lap_time

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary."""
        out: dict[str, Any] = {"success": self.success, "status": self.status,
                               "message": self.message,
                               "lap_time_s": self.lap_time if self.success else None,
                               "reference_lap_time_s": self.reference_lap_time,
                               "time_lost_s": self.time_lost if self.success else None}
        out.update({k: v for k, v in self.stats.items()
                    if isinstance(v, int | float | str | bool)})
        return out


class ClosedLoop:
    """The servo and the plant, ready to integrate.

    Parameters
    ----------
    vehicle : Vehicle
        The car.
    track : Track
        The track.
    reference : Reference
        The lap to follow (:func:`servo.reference.reference_from_result`).
    options : ServoOptions, optional
        Settings.
    schedule : GainSchedule, optional
        Gains; default designed at ``options.n_gains`` speeds over the reference's range.
    """

    def __init__(self, vehicle: Vehicle, track: Track, reference: Reference,
                 options: ServoOptions | None = None, schedule: GainSchedule | None = None):
        opt = options or ServoOptions()
        if opt.split not in SPLITS:
            raise InputError(f"unknown split {opt.split!r}; expected one of {SPLITS}",
                             where="split")
        if not (math.isfinite(opt.governor_band) and 0.0 < opt.governor_band < 1.0):
            raise InputError(f"governor band {opt.governor_band!r} is outside (0, 1); "
                             "expected a fraction (-) of the motor's speed limit",
                             where="governor_band")
        self.vehicle, self.track, self.ref, self.opt = vehicle, track, reference, opt
        self.model = model = SingleTrack(vehicle, track)
        if schedule is None:
            v_lo = max(opt.v_min, float(np.min(reference.v)))
            v_hi = min(float(np.max(reference.v)), model.top_speed * (1 - 1e-3))
            schedule = GainSchedule.design(model, np.linspace(v_lo, max(v_hi, v_lo),
                                                              max(opt.n_gains, 1)), opt.weights)
        self.schedule = schedule
        gains = schedule.gains.copy()
        if not opt.integral:
            gains[:, :, 5:] = 0.0
        self._ksp = schedule.speeds.tolist()
        self._kg = [g.ravel().tolist() for g in gains]
        # reference and feed-forward on the reference grid
        ref = reference
        v, kp = ref.v, ref.kappa_path
        beta = model.steady_sideslip(v, kp)
        self.xi_body_ref = ref.xi - beta
        self.delta_ff = model.steady_steer(v, kp) if opt.feedforward else 0.0 * v
        fyf = model.m * v**2 * kp * model.wf
        res = np.interp(v, model.v_table, model.resistance_table)
        self.fx_ff = (model.m * ref.ax + res + fyf * np.sin(self.delta_ff)
                      if opt.feedforward else 0.0 * v)
        cols = (v, ref.n, v * np.sin(ref.xi), self.xi_body_ref, v * kp, self.delta_ff,
                self.fx_ff)
        self._rtab = [c.tolist() for c in cols]
        self._rds = ref.ds
        self._rn = len(ref.s)
        self.nfev = 0

    # ---------------------------------------------------------------- pieces
    def reference_at(self, s: float) -> list[float]:
        """Return the reference (v, n, n_dot, xi_body, r, delta_ff, F_x_ff) at ``s``.

        Parameters
        ----------
        s : float
            Distance along the track (m); wrapped on a closed track.
        """
        if self.ref.closed:
            s = s % self.ref.length
        q = s / self._rds
        i = int(q)
        if i < 0:
            i, w = 0, 0.0
        elif i >= self._rn - 1:
            i, w = self._rn - 2, 1.0
        else:
            w = q - i
        return [c[i] + w * (c[i + 1] - c[i]) for c in self._rtab]

    def gain_at(self, v: float) -> list[float]:
        """Return the scheduled gain (row-major 2 x 7) at speed ``v``.

        Parameters
        ----------
        v : float
            Speed (m/s).
        """
        sp = self._ksp
        if v <= sp[0] or len(sp) == 1:
            return self._kg[0]
        if v >= sp[-1]:
            return self._kg[-1]
        i = 0
        while sp[i + 1] < v:
            i += 1
        w = (v - sp[i]) / (sp[i + 1] - sp[i])
        g0, g1 = self._kg[i], self._kg[i + 1]
        return [a + w * (b - a) for a, b in zip(g0, g1, strict=True)]

    def control(self, y: Any) -> tuple:
        """Evaluate the controller at the augmented state ``y``.

        Parameters
        ----------
        y : sequence of float
            Augmented state (9,): ``s`` (m), ``vx`` (m/s), ``n`` (m), ``n_dot`` (m/s),
            ``xi`` (rad), ``r`` (rad/s), steer ``delta`` (rad) and the two integrator
            states of the speed (m) and lateral offset (m s) errors.

        Returns
        -------
        tuple
            ``(u, delta_cmd, fx_cmd, fx, limited, zdot, ref)`` with ``u`` the plant
            input (4,), the steer command (rad), the force demanded and allocated (N),
            the limit flag, the integrator rates and the reference at ``s``.
        """
        m = self.model
        opt = self.opt
        s, vx, n, nd, xi, r, d, zv, zn = y
        rv, rn, rnd, rxi, rr, dff, fff = ref = self.reference_at(s)
        if opt.preview > 0:  # steer feed-forward from the path a little ahead
            dff = self.reference_at(s + opt.preview * vx)[5]
        ev, en, end, exi, er = vx - rv, n - rn, nd - rnd, xi - rxi, r - rr
        k = self.gain_at(vx)
        fb_fx = -(k[0] * ev + k[1] * en + k[2] * end + k[3] * exi + k[4] * er
                  + k[5] * zv + k[6] * zn)
        fb_d = -(k[7] * ev + k[8] * en + k[9] * end + k[10] * exi + k[11] * er
                 + k[12] * zv + k[13] * zn)
        fx_cmd = fff + fb_fx
        d_cmd = dff + fb_d
        # lateral demand of each axle from the current slip angles (linear tyre)
        cxi = math.cos(xi)
        vy = (nd - vx * math.sin(xi)) / cxi
        fe_max, ke, fm_max, fr_max, res_v, _ = m._lookup(vx)
        # axle loads and shares of the axle model at the acceleration the demand gives
        ax_q = (fx_cmd - res_v) / m.m
        fzf, fzr = m.axle_loads(vx, ax_q)
        wdf, wbf = 0.0, m.brake_front_share(vx, ax_q)  # rear drive (the plant's)
        af = d - math.atan2(vy + m.lf * r, vx)
        ar = -math.atan2(vy - m.lr * r, vx)
        use = opt.friction_use
        cap_f = axle_capacity(fzf, m.cf * af, m.mu_x, m.mu_y, use)
        cap_r = axle_capacity(fzr, m.cr * ar, m.mu_x, m.mu_y, use)
        # allocation (servo.allocation.allocate, inlined for speed)
        f_hi = (fe_max + fm_max) * m.governor(vx, opt.governor_band)
        if wdf > 1e-12:
            f_hi = min(f_hi, cap_f / wdf)
        if wdf < 1.0 - 1e-12:
            f_hi = min(f_hi, cap_r / (1.0 - wdf))
        f_lo = -math.inf
        if wbf > 1e-12:
            f_lo = max(f_lo, -cap_f / wbf)
        if wbf < 1.0 - 1e-12:
            f_lo = max(f_lo, -cap_r / (1.0 - wbf))
        limited = 0
        if fx_cmd > f_hi:
            f, limited = f_hi, 1
        elif fx_cmd < f_lo:
            f, limited = f_lo, -1
        else:
            f = fx_cmd
        te = tm = fb = 0.0
        if f > 0.0:
            tot = fe_max + fm_max
            if opt.split == "proportional":
                fe, fm = f * fe_max / tot, f * fm_max / tot
            elif opt.split == "engine_first":
                fe = min(f, fe_max)
                fm = f - fe
            else:
                fm = min(f, fm_max)
                fe = f - fm
            te = fe / ke if ke > 0 else 0.0
            tm = fm / m.k_motor_drive
        elif f < 0.0:
            regen = min(fr_max, (1.0 - wbf) * (-f))
            tm = -regen / m.k_motor_regen
            fb = -f - regen
        # steering command limit: the rack, and (slip limiter) no further than the
        # front tyre's peak slip angle, past which more steer only adds drag
        dmax = self.vehicle.chassis.max_steer
        d_hi, d_lo = dmax, -dmax
        if opt.slip_limit > 0:
            theta = math.atan2(vy + m.lf * r, vx)
            a_pk = opt.slip_limit * m.mu_y * fzf * opt.friction_use / m.cf
            d_hi, d_lo = min(d_hi, theta + a_pk), max(d_lo, theta - a_pk)
        d_lim = min(max(d_cmd, d_lo), d_hi)
        # integrators with conditional anti-windup
        zvd, znd = -ev, -en
        if opt.anti_windup:  # each integrator belongs to the actuator it mainly drives
            over_x = fx_cmd - f
            over_d = d_cmd - d_lim
            if over_x != 0.0 and (-k[5] * zvd) * over_x > 0:
                zvd = 0.0
            if over_d != 0.0 and (-k[13] * znd) * over_d > 0:
                znd = 0.0
        if not opt.integral:
            zvd = znd = 0.0
        return (te, tm, fb, d), d_lim, fx_cmd, f, limited, (zvd, znd), ref

    def rhs(self, t: float, y: Any) -> list[float]:
        """Return the right-hand side of the closed loop (for ``solve_ivp``).

        Parameters
        ----------
        t : float
            Time (s); unused, the loop is time-invariant.
        y : sequence of float
            Augmented state (9,): ``s`` (m), ``vx`` (m/s), ``n`` (m), ``n_dot`` (m/s),
            ``xi`` (rad), ``r`` (rad/s), steer ``delta`` (rad) and the two integrator
            states of the speed (m) and lateral offset (m s) errors.
        """
        self.nfev += 1
        y = y.tolist() if isinstance(y, np.ndarray) else y
        u, d_lim, _, _, _, (zvd, znd), _ = self.control(y)
        xdot = self.model._eval(y, u, True)
        if self.opt.force_offset or self.opt.lateral_force_offset:
            xdot = list(xdot)
            ax = self.opt.force_offset / self.model.m
            ay = self.opt.lateral_force_offset / self.model.m
            xdot[1] += ax
            xdot[3] += ax * math.sin(y[4]) + ay * math.cos(y[4])
        ch = self.vehicle.chassis
        dd = (d_lim - y[6]) / self.opt.steer_tau
        dd = min(max(dd, -ch.max_steer_rate), ch.max_steer_rate)
        return [*xdot, dd, zvd, znd]

    def operating_point(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the reference state (6,) and feed-forward input (4,) at ``s``.

        ``SingleTrack.linearize(*loop.operating_point(s))`` gives eqs. 3-4 at that
        point of the reference.

        Parameters
        ----------
        s : float
            Distance along the track (m).
        """
        from .allocation import allocate

        rv, rn, rnd, rxi, rr, dff, fff = self.reference_at(s)
        a = allocate(self.model, rv, fff, split=self.opt.split)
        return (np.array([s, rv, rn, rnd, rxi, rr]),
                np.array([a.t_e, a.t_m, a.f_b, dff]))

    def start(self) -> tuple[float, float]:
        """Return where the closed loop starts: ``(s0, t0)`` in m and s.

        At ``s = 0``, unless the reference is slower than ``v_min`` there (a standing
        start): then at the first point where it reaches ``v_min``, and the
        reference's own time to that point ``t0`` is added to the lap time.
        """
        ref = self.ref
        fast = np.nonzero(ref.v >= self.opt.v_min)[0]
        if fast.size == 0:
            raise InputError(f"the reference never reaches {self.opt.v_min:g} m/s; the "
                             "servo needs a moving car", where="v")
        i = int(fast[0])
        return float(ref.s[i]), float(ref.t[i] - ref.t[0])

    def initial_state(self) -> np.ndarray:
        """Return the reference state at the start (:meth:`start`), integrals zero."""
        s0, _ = self.start()
        rv, rn, rnd, rxi, rr, dff, _ = self.reference_at(s0)
        return np.array([s0, max(rv, self.opt.v_min), rn, rnd, rxi, rr, dff, 0.0, 0.0])

    # ---------------------------------------------------------------- run
    def run(self, y0: np.ndarray | None = None, t_max: float | None = None) -> ServoResult:
        """Integrate one lap and record it.

        Parameters
        ----------
        y0 : ndarray, optional
            Start state (9,); default :meth:`initial_state`.
        t_max : float, optional
            Time limit (s); default 3 x the reference lap time + 10.
        """
        opt = self.opt
        wall = time.perf_counter()
        y0 = self.initial_state() if y0 is None else np.asarray(y0, dtype=float)
        t_max = 3.0 * self.ref.lap_time + 10.0 if t_max is None else float(t_max)
        length = self.ref.length
        w_edge = float(max(np.max(self.track.w_left), np.max(self.track.w_right)))

        def ev_end(t: float, y: Any) -> float:
            return y[0] - length
        ev_end.terminal, ev_end.direction = True, 1  # type: ignore[attr-defined]

        def ev_stall(t: float, y: Any) -> float:
            return y[1] - 0.5 * opt.v_min
        ev_stall.terminal, ev_stall.direction = True, -1  # type: ignore[attr-defined]

        def ev_off(t: float, y: Any) -> float:
            return w_edge + opt.off_track - abs(y[2])
        ev_off.terminal, ev_off.direction = True, -1  # type: ignore[attr-defined]

        self.nfev = 0
        if opt.method == "rk4":
            ts, ys, which = _rk4(self.rhs, y0, t_max, opt.max_step, (ev_end, ev_stall, ev_off))
            ok_int, msg_int = True, "fixed-step RK4"
        else:
            sol = solve_ivp(self.rhs, (0.0, t_max), y0, method=opt.method,
                            max_step=opt.max_step, rtol=opt.rtol, atol=opt.atol,
                            events=(ev_end, ev_stall, ev_off))
            ts, ys = sol.t, sol.y.T
            which = next((i for i, e in enumerate(sol.t_events) if len(e)), None)
            if which is not None:
                ts = np.append(ts[ts < sol.t_events[which][0]], sol.t_events[which][0])
                ys = np.vstack([ys[: len(ts) - 1], sol.y_events[which][0]])
            ok_int, msg_int = sol.success, sol.message
        run_time = time.perf_counter() - wall
        if which == 0:
            success, status, message = True, "ok", "lap complete"
        elif which == 1:
            success, status, message = False, "stalled", (
                f"the car stalled at s = {ys[-1, 0]:.1f} m (speed below {0.5 * opt.v_min:g} "
                "m/s)")
        elif which == 2:
            success, status, message = False, "off_track", (
                f"the car left the track at s = {ys[-1, 0]:.1f} m (n = {ys[-1, 2]:.2f} m)")
        elif not ok_int:
            success, status, message = False, "integrator", str(msg_int)
        else:
            success, status, message = False, "timeout", (
                f"the lap did not finish in {t_max:.1f} s (s = {ys[-1, 0]:.1f} m)")
        s0, t0 = self.start()
        if y0[0] != s0:
            t0 = 0.0
        ch = self._record(ts + t0, ys)
        lap_time = float(ts[-1]) + t0 if success else math.nan
        stats = self._stats(ch, success)
        stats.update(run_time_s=run_time, nfev=self.nfev, steps=int(len(ts)),
                     start_s=float(y0[0]), start_time_s=t0,
                     method=opt.method, reference_solver=self.ref.solver,
                     n_gain_speeds=int(len(self.schedule.speeds)))
        if success:
            stats["time_lost_s"] = lap_time - self.ref.lap_time
            stats["time_lost_pct"] = 100.0 * (lap_time / self.ref.lap_time - 1.0)
        return ServoResult(success, status, message, lap_time, self.ref.lap_time, ch, stats)

    def _record(self, ts: np.ndarray, ys: np.ndarray) -> dict[str, np.ndarray]:
        m = self.model
        rows = []
        for y in ys.tolist():
            u, d_lim, fx_cmd, f, lim, _, ref = self.control(y)
            fo = m.forces(y[:6], u)
            rows.append((*u, d_lim, fx_cmd, f, lim, fo.f_engine, fo.f_motor, fo.ellipse_f,
                         fo.ellipse_r, *ref[:5]))
        a = np.array(rows)
        s = ys[:, 0]
        ref = self.ref
        sm = s % ref.length if ref.closed else np.clip(s, 0, ref.length)
        psi_c = np.interp(sm, ref.s, ref.psi_c) + (np.floor(s / ref.length) * (ref.psi_c[-1]
                                                    - ref.psi_c[0]) if ref.closed else 0.0)
        vx, xi = ys[:, 1], ys[:, 4]
        psi = psi_c + xi
        psi_ref = psi_c + a[:, 15]
        n = ys[:, 2]
        wl = np.interp(sm, self.track.s, self.track.w_left)
        wr = np.interp(sm, self.track.s, self.track.w_right)
        half = 0.5 * self.vehicle.width
        ch = {
            "t": ts, "s": s, "vx": vx, "n": n, "n_dot": ys[:, 3], "xi": xi, "r": ys[:, 5],
            "psi": psi, "vy": (ys[:, 3] - vx * np.sin(xi)) / np.cos(xi),
            "v_ref": a[:, 12], "n_ref": a[:, 13], "xi_ref": a[:, 15], "psi_ref": psi_ref,
            "psi_path_ref": psi_c + np.interp(sm, ref.s, ref.xi),
            "e_v": vx - a[:, 12], "e_n": n - a[:, 13], "e_psi": psi - psi_ref,
            "T_e": a[:, 0], "T_m": a[:, 1], "F_b": a[:, 2], "delta_f": a[:, 3],
            "delta_cmd": a[:, 4], "F_x_cmd": a[:, 5], "F_x": a[:, 6], "limited": a[:, 7],
            "gear": np.array([m.gear(v) for v in vx]),
            "engine_force": a[:, 8], "motor_force": a[:, 9],
            "ellipse_f": a[:, 10], "ellipse_r": a[:, 11],
            "ellipse": np.maximum(a[:, 10], a[:, 11]),
            "z_v": ys[:, 7], "z_n": ys[:, 8],
            "edge_margin": np.minimum(wl - n, wr + n) - half,
        }
        return ch

    def _stats(self, ch: dict[str, np.ndarray], success: bool) -> dict[str, Any]:
        t = ch["t"]
        dt = np.diff(t)

        def frac(mask: np.ndarray) -> float:
            return float(np.sum(dt * mask[:-1]) / max(t[-1] - t[0], 1e-12)) if len(t) > 1 \
                else 0.0

        def rms(a: np.ndarray) -> float:
            return float(np.sqrt(np.sum(dt * a[:-1] ** 2) / max(t[-1] - t[0], 1e-12))) \
                if len(t) > 1 else 0.0

        lim = ch["limited"]
        return {
            "max_abs_speed_error_mps": float(np.max(np.abs(ch["e_v"]))),
            "rms_speed_error_mps": rms(ch["e_v"]),
            "max_abs_offset_error_m": float(np.max(np.abs(ch["e_n"]))),
            "rms_offset_error_m": rms(ch["e_n"]),
            "max_abs_yaw_error_rad": float(np.max(np.abs(ch["e_psi"]))),
            "rms_yaw_error_rad": rms(ch["e_psi"]),
            "max_abs_offset_m": float(np.max(np.abs(ch["n"]))),
            "min_edge_margin_m": float(np.min(ch["edge_margin"])),
            "max_ellipse": float(np.max(ch["ellipse"])),
            "time_at_friction_limit_frac": frac(ch["ellipse"] > 1 - 1e-6),
            "time_drive_limited_frac": frac(lim > 0),
            "time_brake_limited_frac": frac(lim < 0),
            "max_engine_torque_nm": float(np.max(ch["T_e"])),
            "max_motor_torque_nm": float(np.max(ch["T_m"])),
            "min_motor_torque_nm": float(np.min(ch["T_m"])),
            "max_brake_force_n": float(np.max(ch["F_b"])),
            "max_abs_steer_rad": float(np.max(np.abs(ch["delta_f"]))),
            "max_speed_mps": float(np.max(ch["vx"])),
        }


def _rk4(f: Any, y0: np.ndarray, t_max: float, h: float, events: tuple) -> tuple:
    """Fixed-step RK4 with terminal events located by linear interpolation."""
    ts, ys = [0.0], [np.asarray(y0, dtype=float)]
    t, y = 0.0, ys[0]
    g_old = [e(t, y) for e in events]
    while t < t_max:
        k1 = np.asarray(f(t, y))
        k2 = np.asarray(f(t + h / 2, y + h / 2 * k1))
        k3 = np.asarray(f(t + h / 2, y + h / 2 * k2))
        k4 = np.asarray(f(t + h, y + h * k3))
        yn = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tn = t + h
        g_new = [e(tn, yn) for e in events]
        for i, (e, g0, g1) in enumerate(zip(events, g_old, g_new, strict=True)):
            d = getattr(e, "direction", 0)
            if (d >= 0 and g0 < 0 <= g1) or (d <= 0 and g0 > 0 >= g1):
                th = g0 / (g0 - g1)
                ts.append(t + th * h)
                ys.append(y + th * (yn - y))
                return np.array(ts), np.array(ys), i
        t, y, g_old = tn, yn, g_new
        ts.append(t)
        ys.append(y)
    return np.array(ts), np.array(ys), None


def simulate(vehicle: Vehicle, track: Track, reference: LapResult | Reference,
             options: ServoOptions | None = None, **kw: Any) -> ServoResult:
    """Run the servo round one lap of ``track`` following ``reference``.

    Parameters
    ----------
    vehicle : Vehicle
        The car.
    track : Track
        The track.
    reference : LapResult or Reference
        The lap to follow; a LapResult is checked first
        (:func:`servo.reference.check_reference`).
    options : ServoOptions, optional
        Settings.
    **kw
        Fields of :class:`ServoOptions` to override (e.g. ``split="motor_first"``).

    Returns
    -------
    ServoResult
    """
    opt = options or ServoOptions()
    if kw:
        opt = replace(opt, **kw)
    ref = reference if isinstance(reference, Reference) else reference_from_result(
        reference, vehicle, track)
    return ClosedLoop(vehicle, track, ref, opt).run()
