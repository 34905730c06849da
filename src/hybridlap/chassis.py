"""Planar single-track (bicycle) model of the car, in path coordinates, and its linearization.

This is the plant of the paper's servo (section 2.4, equations 1-4). The paper's state
``x = (x, x_dot, y, y_dot, psi, psi_dot)`` (its eq. 1) is written here relative to a
reference path (the track centreline, curvature ``kappa(s)``):

====  =========  ======  =====================================================
idx   name       unit    meaning
====  =========  ======  =====================================================
0     ``s``      m       progress along the centreline (the paper's ``x``)
1     ``vx``     m/s     longitudinal (body) speed (``x_dot``)
2     ``n``      m       lateral offset from the centreline, positive left (``y``)
3     ``n_dot``  m/s     its rate (``y_dot``)
4     ``xi``     rad     body heading relative to the centreline (``psi`` minus the
                         centreline heading)
5     ``r``      rad/s   yaw rate (``psi_dot``)
====  =========  ======  =====================================================

The inputs are the paper's eq. 2, ``u = (T_e, T_m, F_b, delta_f)``: engine torque at the
crank (N*m, >= 0: the one-way clutch), motor torque at its shaft (N*m, < 0 regenerates),
friction brake force at the wheels (N, >= 0) and front road-wheel steer (rad).

Model
-----
* Body: ``m (vx_dot - vy r) = Fx_f cos(d) - Fy_f sin(d) + Fx_r - R(vx)``,
  ``m (vy_dot + vx r) = Fx_f sin(d) + Fy_f cos(d) + Fy_r``,
  ``Iz r_dot = lf (Fx_f sin(d) + Fy_f cos(d)) - lr Fy_r``; ``R`` is drag plus rolling
  resistance (:func:`hybridlap.physics.resistance`), applied at the centre of gravity.
* Path: ``s_dot = (vx cos(xi) - vy sin(xi)) / (1 - n kappa)``,
  ``n_dot = vx sin(xi) + vy cos(xi)``, ``xi_dot = r - kappa s_dot``. The body lateral
  speed is recovered from the state as ``vy = (n_dot - vx sin(xi)) / cos(xi)``.
* Normal loads: the axle model of :mod:`hybridlap.axles` (the QSS's and the OCP's):
  static share, aero balance and the quasi-steady longitudinal load transfer
  ``m a_x h / L``, with ``a_x`` the acceleration the commanded tyre forces give (static,
  ``Fz lr / L`` and ``Fz lf / L``, for the point mass: ``cog_height`` 0). Braking by the
  brake balance. The drive is on the rear axle whatever ``driveline.driven_axle`` says:
  this is the paper's rear-driven car (all-wheel drive is not modelled here).
* Tyres: linear in slip angle (cornering stiffness ``cf``, ``cr``), saturated on each
  axle at the friction ellipse: the longitudinal force is first clipped to
  ``mu_x Fz_axle``, then the lateral force to ``mu_y Fz_axle sqrt(1 - (Fx/(mu_x Fz_axle))^2)``.
  Slip angles ``a_f = d - atan2(vy + lf r, vx)``, ``a_r = -atan2(vy - lr r, vx)``.
* Powertrain (rear-wheel drive), from :mod:`hybridlap.physics` and nothing else: the
  engine wheel force is ``T_e * primary * gear * fd * eta / r_t`` in the gear in use
  (:func:`~hybridlap.physics.engine_gear`), capped at the full-load envelope
  (:func:`~hybridlap.physics.engine_force_max`); the motor force is
  ``T_m * mr * fd * eta / r_t`` when driving and ``T_m * mr * fd / (eta r_t)`` when
  regenerating, capped by :func:`~hybridlap.physics.motor_force_max` and
  :func:`~hybridlap.physics.regen_force_max`. The envelopes are tabulated once on a
  fine speed grid so that the right-hand side is fast scalar code.
* Brakes (brake-by-wire blending): the total braking ``B = F_b + F_regen`` is meant to
  be shared in proportion to the axle loads; the friction brake fills the front axle's
  share first, ``F_b,front = min(F_b, B Fz_f / Fz)``, and the rest of ``F_b`` acts on the
  rear. Regeneration acts on the rear (driven) axle.

The linearization (:meth:`SingleTrack.linearize`) is a central-difference Jacobian of
the same right-hand side; by default with the tyres in their linear range (cornering
stiffness, no saturation) and the actuator envelopes open, which is the model the
controller is designed on. ``C`` picks ``(x_dot, y, psi)`` of the paper's eq. 5, i.e.
``(vx, n, xi)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import axles
from . import physics as ph
from .errors import InputError
from .params import Vehicle
from .track import Track

STATE_NAMES = ("s", "vx", "n", "n_dot", "xi", "r")  #: state names (eq. 1 in path coordinates)
STATE_UNITS = ("m", "m/s", "m", "m/s", "rad", "rad/s")
INPUT_NAMES = ("T_e", "T_m", "F_b", "delta_f")  #: input names (eq. 2)
INPUT_UNITS = ("N*m", "N*m", "N", "rad")
OUTPUT_NAMES = ("vx", "n", "xi")  #: outputs y = C x (eq. 5: x_dot, y, psi)
#: index of the outputs in the state
OUTPUT_INDEX = (1, 2, 4)


def _floats(a: Any, n: int) -> list[float]:
    out = np.asarray(a, dtype=float).ravel().tolist()
    if len(out) != n:
        raise InputError(f"expected {n} values, got {len(out)}")
    return out


@dataclass(frozen=True)
class AxleForces:
    """Tyre forces and friction use of one evaluation of the model (SI units).

    Attributes
    ----------
    fx_f, fx_r, fy_f, fy_r : float
        Longitudinal and lateral tyre forces on the front and rear axle (N).
    fz_f, fz_r : float
        Axle normal loads (N).
    f_engine, f_motor, f_brake_front, f_brake_rear : float
        Engine and motor wheel forces (N; motor < 0 regenerates) and friction brake
        forces (N, >= 0).
    ellipse_f, ellipse_r : float
        Friction-ellipse use of each axle (-), <= 1 by construction of the tyre.
    alpha_f, alpha_r : float
        Slip angles (rad).
    """

    fx_f: float
    fx_r: float
    fy_f: float
    fy_r: float
    fz_f: float
    fz_r: float
    f_engine: float
    f_motor: float
    f_brake_front: float
    f_brake_rear: float
    ellipse_f: float
    ellipse_r: float
    alpha_f: float
    alpha_r: float


class SingleTrack:
    """The single-track model of a vehicle on a track (or on a straight).

    Parameters
    ----------
    vehicle : Vehicle
        The car (its ``chassis`` section gives ``lf``, ``lr``, ``yaw_inertia``, ``cf``,
        ``cr`` and the steering limits).
    track : Track, optional
        The reference path; ``None`` for an endless straight (``kappa = 0``).
    final_drive, motor_ratio : float, optional
        Gearing (-); default the vehicle's.
    v_max : float, optional
        Highest speed of the powertrain tables (m/s); default 1.5 x top speed + 5.
    dv : float
        Spacing of the powertrain tables (m/s).
    """

    def __init__(self, vehicle: Vehicle, track: Track | None = None,
                 final_drive: float | None = None, motor_ratio: float | None = None,
                 v_max: float | None = None, dv: float = 0.01):
        self.vehicle = vehicle
        self.track = track
        fd = vehicle.driveline.final_drive if final_drive is None else float(final_drive)
        mr = vehicle.driveline.motor_ratio if motor_ratio is None else float(motor_ratio)
        self.fd, self.mr = fd, mr
        ch = vehicle.chassis
        for key, unit in (("yaw_inertia", "kg*m^2"), ("cf", "N/rad"), ("cr", "N/rad")):
            if getattr(ch, key) is None:
                raise InputError(f"the servo's single-track model needs [chassis] {key} "
                                 f"({unit}); vehicle {vehicle.name!r} has none",
                                 where=f"chassis.{key}")
        self.m = vehicle.mass
        self.lf, self.lr = ch.lf, ch.lr
        self.iz: float = float(ch.yaw_inertia)  # type: ignore[arg-type]  # checked above
        self.cf: float = float(ch.cf)  # type: ignore[arg-type]
        self.cr: float = float(ch.cr)  # type: ignore[arg-type]
        self.wheelbase = ch.lf + ch.lr
        self.wf = ch.lr / self.wheelbase  # front share of the normal load
        self.wr = ch.lf / self.wheelbase
        self.mu_x, self.mu_y = vehicle.tyre.mu_x, vehicle.tyre.mu_y
        self._P = axles.pack(vehicle)
        self._ax = axles.backend("python")  # the axle model, plain Python scalars
        self.top_speed = ph.top_speed(vehicle, fd, mr)
        self.speed_cap = ph.speed_cap(fd, mr, vehicle)
        vm = 1.5 * self.top_speed + 5.0 if v_max is None else float(v_max)
        self._tables(vm, dv)
        if track is not None:
            s = np.asarray(track.s, dtype=float)
            k = np.asarray(track.kappa, dtype=float)
            if track.closed:
                s, k = np.append(s, track.length), np.append(k, k[0])
            self._ks, self._kk = s, k
            self._kds = float(np.mean(np.diff(s)))
            self._kuniform = bool(np.allclose(np.diff(s), self._kds, rtol=1e-6, atol=1e-9))
            self._klist = k.tolist()
            self.length = float(track.length)
            self.closed = bool(track.closed)
        else:
            self.length, self.closed = math.inf, False

    # ------------------------------------------------------------------ tables
    def _tables(self, v_max: float, dv: float) -> None:
        veh, fd, mr = self.vehicle, self.fd, self.mr
        v = np.arange(0.0, v_max + dv, dv)
        r_t, eta = veh.tyre.radius, veh.driveline.efficiency
        fe = np.asarray(ph.engine_force_max(v, fd, veh), dtype=float) * np.ones_like(v)
        if veh.engine is not None:
            gb = veh.gearbox
            assert gb is not None
            gear = ph.engine_gear(v, fd, veh)
            ratio = np.where(gear > 0, np.asarray(gb.ratios)[np.maximum(gear - 1, 0)], 0.0)
            ke = gb.primary * ratio * fd * eta / r_t  # wheel force per crank torque (1/m)
        else:
            gear, ke = np.zeros(v.shape, dtype=int), np.zeros_like(v)
        self.k_motor_drive = mr * fd * eta / r_t  #: wheel force per motor torque, driving (1/m)
        self.k_motor_regen = mr * fd / (eta * r_t)  #: the same when regenerating (1/m)
        fm = np.asarray(ph.motor_force_max(v, fd, mr, veh), dtype=float) * np.ones_like(v)
        fr = np.asarray(ph.regen_force_max(v, fd, mr, veh), dtype=float) * np.ones_like(v)
        self.v_table = v
        self.engine_force_table = fe
        self.engine_gain_table = ke
        self.gear_table = gear
        self.motor_force_table = fm
        self.regen_force_table = fr
        self.resistance_table = np.asarray(ph.resistance(v, veh), dtype=float)
        self.normal_load_table = np.asarray(ph.normal_load(v, veh), dtype=float) * np.ones_like(v)
        self._dv, self._nv = float(dv), len(v)
        self._lists = [a.tolist() for a in (fe, ke, fm, fr, self.resistance_table,
                                            self.normal_load_table)]

    def _lookup(self, vx: float) -> tuple[float, float, float, float, float, float]:
        """Powertrain envelopes at ``vx``: Fe_max, ke, Fm_max, Fr_max, R, Fz."""
        q = max(vx, 0.0) / self._dv
        i = int(q)
        if i >= self._nv - 1:
            i, w = self._nv - 2, 1.0
        else:
            w = q - i
        out = []
        for a in self._lists:
            a0 = a[i]
            out.append(a0 + w * (a[i + 1] - a0))
        # the gear ratio is piecewise constant: take the lower node's (no smeared shift)
        out[1] = self._lists[1][i] if w < 1.0 else self._lists[1][i + 1]
        return out[0], out[1], out[2], out[3], out[4], out[5]

    def envelopes(self, vx: float) -> dict[str, float]:
        """Actuator envelopes at speed ``vx`` (m/s).

        Returns
        -------
        dict
            ``engine_force_max`` (N, wheel), ``engine_torque_max`` (N*m, crank, in the
            gear in use), ``engine_gain`` (wheel force per crank torque, 1/m),
            ``motor_force_max`` and ``regen_force_max`` (N, wheel), ``motor_torque_max``
            and ``regen_torque_max`` (N*m, shaft), ``resistance`` and ``normal_load`` (N).
        """
        fe, ke, fm, fr, res, fz = self._lookup(vx)
        return {"engine_force_max": fe, "engine_gain": ke,
                "engine_torque_max": fe / ke if ke > 0 else 0.0,
                "motor_force_max": fm, "regen_force_max": fr,
                "motor_torque_max": fm / self.k_motor_drive,
                "regen_torque_max": fr / self.k_motor_regen,
                "resistance": res, "normal_load": fz}

    def governor(self, vx: float, band: float = 5e-3) -> float:
        """Drive factor (-) of the speed governor at the motor's mechanical limit.

        1 below ``(1 - band)`` times :func:`hybridlap.physics.speed_cap`, falling
        linearly to 0 at the cap (a hard cut would chatter).
        """
        cap = self.speed_cap
        if not math.isfinite(cap):
            return 1.0
        return min(max((cap - vx) / (band * cap), 0.0), 1.0)

    def gear(self, vx: float) -> int:
        """Engine gear in use (1-based, 0 if none) at speed ``vx`` (m/s)."""
        q = max(vx, 0.0) / self._dv
        return int(self.gear_table[min(int(q), self._nv - 1)])

    def kappa(self, s: float) -> float:
        """Centreline curvature (1/m) at ``s`` (m); 0 on a straight."""
        if self.track is None:
            return 0.0
        if self.closed:
            s = s % self.length
        if self._kuniform:
            q = s / self._kds
            i = int(q)
            if i < 0:
                return self._klist[0]
            if i >= len(self._klist) - 1:
                return self._klist[-1]
            w = q - i
            return self._klist[i] + w * (self._klist[i + 1] - self._klist[i])
        return float(np.interp(s, self._ks, self._kk))

    # ------------------------------------------------------------------ forces
    def forces(self, x: Any, u: Any, saturate: bool = True) -> AxleForces:
        """Tyre and powertrain forces at state ``x`` (6,) and input ``u`` (4,).

        Parameters
        ----------
        x, u : array_like
            State and input (see the module docstring for order and units).
        saturate : bool
            Apply the actuator envelopes and the tyre friction limits (the plant); False
            gives the linear tyre and open envelopes (the design model).
        """
        return self._eval(_floats(x, 6), _floats(u, 4), saturate,
                          want_forces=True)

    def rhs(self, x: Any, u: Any, saturate: bool = True, kappa: float | None = None
            ) -> np.ndarray:
        """State derivative ``x_dot = f(x, u)`` (eq. 3 before linearization).

        Parameters
        ----------
        x : array_like, shape (6,)
            State ``(s, vx, n, n_dot, xi, r)`` in m, m/s, m, m/s, rad, rad/s.
        u : array_like, shape (4,)
            Input ``(T_e, T_m, F_b, delta_f)`` in N*m, N*m, N, rad.
        saturate : bool
            As :meth:`forces`.
        kappa : float, optional
            Override the centreline curvature (1/m) at ``s``.

        Returns
        -------
        ndarray, shape (6,)
        """
        return np.array(self._eval(_floats(x, 6), _floats(u, 4), saturate, kappa=kappa))

    def _eval(self, x: Any, u: Any, saturate: bool, kappa: float | None = None,
              want_forces: bool = False) -> Any:
        """Right-hand side (or forces) for Python-float sequences ``x``, ``u`` (fast path)."""
        s, vx, n, nd, xi, r = x[0], x[1], x[2], x[3], x[4], x[5]
        te, tm, fb, d = u[0], u[1], u[2], u[3]
        k_c = self.kappa(s) if kappa is None else float(kappa)
        fe_max, ke, fm_max, fr_max, res, fz = self._lookup(vx)
        cxi, sxi = math.cos(xi), math.sin(xi)
        vy = (nd - vx * sxi) / cxi
        # powertrain (wheel forces)
        if saturate:
            te_max = fe_max / ke if ke > 0 else 0.0
            te = min(max(te, 0.0), te_max)
            fb = max(fb, 0.0)
        f_e = te * ke
        if tm >= 0.0:
            f_m = tm * self.k_motor_drive
            if saturate:
                f_m = min(f_m, fm_max)
        else:
            f_m = tm * self.k_motor_regen
            if saturate:
                f_m = max(f_m, -fr_max)
        regen = max(-f_m, 0.0)
        total_brake = fb + regen
        # axle loads with the quasi-steady longitudinal load transfer of the force the
        # tyres are asked for (hybridlap.axles; static for the point mass)
        fzf, fzr = self.axle_loads(vx, (f_e + f_m - fb - res) / self.m)
        wbf = self._ax.brake_front_share(fzf, fzr, fzf, fzr, self._P)  # by load (see below)
        fb_f = min(fb, wbf * total_brake) if fb > 0.0 else 0.0
        fb_r = fb - fb_f
        fxf = -fb_f
        fxr = f_e + f_m - fb_r  # the single-track car is rear-driven (the paper's)
        # tyres
        af = d - math.atan2(vy + self.lf * r, vx)
        ar = -math.atan2(vy - self.lr * r, vx)
        fyf = self.cf * af
        fyr = self.cr * ar
        pot = self._ax.axle_potentials
        pxf, pyf = pot(fzf, fyf, self._P)
        pxr, pyr = pot(fzr, fyr, self._P)
        if saturate:
            cap = self._ax.axle_fx_capacity
            fxf = min(max(fxf, -pxf), pxf)
            fxr = min(max(fxr, -pxr), pxr)
            cyf = cap(fxf, pyf, pxf)  # lateral force left after the longitudinal
            cyr = cap(fxr, pyr, pxr)
            fyf = min(max(fyf, -cyf), cyf)
            fyr = min(max(fyr, -cyr), cyr)
        if want_forces:
            use = self._ax.axle_usage
            ef, er = use(fxf, fyf, pxf, pyf), use(fxr, fyr, pxr, pyr)
            return AxleForces(fxf, fxr, fyf, fyr, fzf, fzr, f_e, f_m, fb_f, fb_r, ef, er,
                              af, ar)
        cd, sd = math.cos(d), math.sin(d)
        res = res if vx >= 0.0 else -res
        vxd = (fxf * cd - fyf * sd + fxr - res) / self.m + vy * r
        vyd = (fxf * sd + fyf * cd + fyr) / self.m - vx * r
        rd = (self.lf * (fxf * sd + fyf * cd) - self.lr * fyr) / self.iz
        sdot = (vx * cxi - vy * sxi) / (1.0 - n * k_c)
        xid = r - k_c * sdot
        ndd = vxd * sxi + vx * cxi * xid + vyd * cxi - vy * sxi * xid
        return sdot, vxd, nd, ndd, xid, rd

    # ------------------------------------------------------------------ helpers
    def axle_loads(self, vx: float, ax: float) -> tuple[float, float]:
        """Front and rear normal loads (N) at ``vx`` (m/s) and acceleration ``ax`` (m/s^2).

        :func:`hybridlap.axles.axle_loads`: static share, aero balance and the
        quasi-steady longitudinal load transfer.
        """
        return self._ax.axle_loads(vx * vx, ax, self._P)

    def brake_front_share(self, vx: float, ax: float) -> float:
        """Front axle's share (-) of the braking at ``vx`` and ``ax`` (the brake balance).

        The ideal balance shares by axle load here (the loads stand in for the
        capacities: the plant's lateral forces come from its slip angles, after the split).
        """
        fzf, fzr = self.axle_loads(vx, ax)
        return self._ax.brake_front_share(fzf, fzr, fzf, fzr, self._P)

    def lateral_speed(self, x: Any) -> float:
        """Body lateral speed ``vy`` (m/s) from the state."""
        _, vx, _, nd, xi, _ = (float(q) for q in x)
        return (nd - vx * math.sin(xi)) / math.cos(xi)

    def understeer_gradient(self) -> float:
        """Linear understeer gradient ``K = m/L (lr/cf - lf/cr)`` (rad per m/s^2)."""
        return self.m / self.wheelbase * (self.lr / self.cf - self.lf / self.cr)

    def steady_steer(self, v: Any, kappa: Any) -> Any:
        """Steady-state road-wheel steer (rad) on path curvature ``kappa`` at ``v``.

        ``delta = kappa (L + K v^2)`` for the linear tyres.
        """
        return kappa * (self.wheelbase + self.understeer_gradient() * v**2)

    def steady_sideslip(self, v: Any, kappa: Any) -> Any:
        """Steady-state body sideslip ``vy/vx`` (rad) on path curvature ``kappa`` at ``v``.

        ``beta = kappa (lr - m v^2 lf / (L cr))``; the body heading is the path heading
        minus ``beta``.
        """
        return kappa * (self.lr - self.m * v**2 * self.lf / (self.wheelbase * self.cr))

    def straight_input(self, vx: float, split: str = "proportional") -> np.ndarray:
        """Input holding constant speed ``vx`` on a straight (drive equals resistance).

        The drive force is shared between engine and motor in proportion to their
        envelopes (the allocation's rule).
        """
        env = self.envelopes(vx)
        need = env["resistance"]
        fe, fm = env["engine_force_max"], env["motor_force_max"]
        tot = fe + fm
        if tot <= need * (1 - 1e-9) or tot <= 0:
            raise InputError(f"the car cannot hold {vx:.3f} m/s on a straight (full-load "
                             f"drive {tot:.1f} N < resistance {need:.1f} N)", where="vx")
        lam = need / tot
        te = lam * fe / env["engine_gain"] if env["engine_gain"] > 0 else 0.0
        tm = lam * fm / self.k_motor_drive
        return np.array([te, tm, 0.0, 0.0])

    # ------------------------------------------------------------------ linearization
    def linearize(self, x0: Any, u0: Any, saturate: bool = False,
                  kappa: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jacobians ``A``, ``B`` and the output matrix ``C`` (eqs. 3-4) at ``(x0, u0)``.

        Central differences of :meth:`rhs`, with steps scaled to each variable; for
        ``T_e``, ``F_b`` (both >= 0) and ``T_m`` (whose wheel-force gain differs between
        drive and regeneration) one-sided differences on the operating side.

        Parameters
        ----------
        x0 : array_like, shape (6,)
            Operating state.
        u0 : array_like, shape (4,)
            Operating input.
        saturate : bool
            False (default): linear tyres and open actuator envelopes, the design
            model. True: the plant as simulated (at the friction limit the saturated
            tyre has no lateral stiffness).
        kappa : float, optional
            Override the centreline curvature (1/m).

        Returns
        -------
        A : ndarray, shape (6, 6)
        B : ndarray, shape (6, 4)
        C : ndarray, shape (3, 6)
            Picks ``(vx, n, xi)``, the paper's ``(x_dot, y, psi)``.
        """
        x0 = np.asarray(x0, dtype=float)
        u0 = np.asarray(u0, dtype=float)
        hx = 1e-6 * np.maximum(np.abs(x0), np.array([1.0, 1.0, 1.0, 1.0, 0.1, 0.1]))
        hu = 1e-6 * np.maximum(np.abs(u0), np.array([10.0, 10.0, 100.0, 0.1]))
        a = np.empty((6, 6))
        b = np.empty((6, 4))
        for j in range(6):
            e = np.zeros(6)
            e[j] = hx[j]
            a[:, j] = (self.rhs(x0 + e, u0, saturate, kappa)
                       - self.rhs(x0 - e, u0, saturate, kappa)) / (2 * hx[j])
        f0 = self.rhs(x0, u0, saturate, kappa)
        for j in range(4):
            e = np.zeros(4)
            e[j] = hu[j]
            # T_e >= 0 and F_b >= 0, and the motor's gain differs between drive and
            # regeneration: differentiate on the operating side of those kinks
            side = 0 if j == 3 else (-1 if (j == 1 and u0[1] < 0) else 1)
            if side == 0:
                b[:, j] = (self.rhs(x0, u0 + e, saturate, kappa)
                           - self.rhs(x0, u0 - e, saturate, kappa)) / (2 * hu[j])
            else:  # second-order one-sided difference
                f1 = self.rhs(x0, u0 + side * e, saturate, kappa)
                f2 = self.rhs(x0, u0 + 2 * side * e, saturate, kappa)
                b[:, j] = side * (-3 * f0 + 4 * f1 - f2) / (2 * hu[j])
        c = np.zeros((3, 6))
        for i, j in enumerate(OUTPUT_INDEX):
            c[i, j] = 1.0
        return a, b, c
