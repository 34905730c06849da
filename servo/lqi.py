"""LQI design on the paper's augmented system (eq. 8), scheduled by speed.

The paper augments ``x_dot = A x + B u``, ``y = C x`` with integral states
``z_dot = r - C x`` (its eqs. 6-7):

    [x_dot]   [ A  0] [x]   [B]       [0]
    [z_dot] = [-C  0] [z] + [0] u  +  [r]          (eq. 8)

and a state feedback ``u = -K [x; z]`` from the continuous algebraic Riccati equation
(LQI). Two facts about that system, checked by :func:`controllability` and by the tests,
decide how it is used here:

1. With the progress ``x`` (here ``s``) in the state, eq. 8 is not controllable:
   ``d/dt (s + z_vx) = x_dot_des`` whatever the inputs. The reference is a function of
   distance, so ``s`` is its independent variable, not a state to regulate: the design
   state is ``(vx, n, n_dot, xi, r)``.
2. The three drive inputs ``T_e``, ``T_m`` and ``F_b`` act along one direction (they
   all make longitudinal wheel force), so ``B`` has rank 2. Two effective inputs
   cannot hold three integrals at zero: with ``C`` picking ``(x_dot, y, psi)`` the
   augmented system loses one more rank at the eigenvalue 0 (the yaw integral is, to
   first order, the lateral offset divided by speed; in steady state the body yaw is
   not free but set by the sideslip the tyres need). The integral action therefore
   acts on ``(x_dot, y)``; the yaw error stays in the proportional part of the
   feedback, against a body-heading reference corrected by the steady-state sideslip.

The LQR is designed on the virtual inputs ``(F_x, delta_f)`` (total longitudinal
wheel force and steer), ``B_v = B T`` with ``T`` the allocation's linear map at the
operating point; :mod:`servo.allocation` then splits ``F_x`` into ``T_e``, ``T_m`` and
``F_b`` within the envelopes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

from hybridlap.chassis import SingleTrack
from hybridlap.errors import InputError

DESIGN_STATES = (1, 2, 3, 4, 5)  #: (vx, n, n_dot, xi, r) of the full state
#: integrated outputs, as rows of C = (vx, n, xi): speed and lateral offset
INTEGRATED_OUTPUTS = (0, 1)


def augment(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the augmented pair of eq. 8: ``([A 0; -C 0], [B; 0])``.

    Parameters
    ----------
    a : ndarray, shape (n, n)
        State matrix ``A``.
    b : ndarray, shape (n, m)
        Input matrix ``B``.
    c : ndarray, shape (p, n)
        Rows of the outputs to integrate, ``C``.
    """
    n, m = b.shape
    p = c.shape[0]
    a_aug = np.zeros((n + p, n + p))
    a_aug[:n, :n] = a
    a_aug[n:, :n] = -c
    b_aug = np.zeros((n + p, m))
    b_aug[:n] = b
    return a_aug, b_aug


@dataclass(frozen=True)
class Controllability:
    """Controllability of a pair ``(A, B)``, by two tests.

    Attributes
    ----------
    n : int
        State dimension.
    rank : int
        Numerical rank of the Kalman matrix ``[B, AB, ..., A^(n-1) B]`` of the
        diagonally scaled pair (singular values above ``tol`` times the largest).
    singular_values : ndarray
        Those singular values, descending (scaled pair).
    pbh_min : float
        Smallest, over the eigenvalues ``lam`` of ``A``, of the smallest singular value
        of ``[A - lam I, B]`` divided by ``||[A, B]||`` (the Popov-Belevitch-Hautus test;
        robust where the Kalman matrix is badly conditioned). Zero means uncontrollable.
    pbh_worst_eig : complex
        The eigenvalue where it is smallest.
    """

    n: int
    rank: int
    singular_values: np.ndarray
    pbh_min: float
    pbh_worst_eig: complex

    @property
    def controllable(self) -> bool:
        """Full rank by the Kalman test and PBH margin above 1e-8."""
        return self.rank == self.n and self.pbh_min > 1e-8


def controllability(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> Controllability:
    """Test controllability of ``(A, B)`` (Kalman rank and PBH).

    The pair is first balanced by a diagonal similarity (``scipy.linalg.matrix_balance``
    on ``A``) and the inputs scaled to unit column norm, so that mixed units (N and rad)
    do not fake a rank loss.

    Parameters
    ----------
    a : ndarray, shape (n, n)
        State matrix ``A``.
    b : ndarray, shape (n, m)
        Input matrix ``B``.
    tol : float
        Relative tolerance on the singular values of the Kalman matrix.
    """
    from scipy.linalg import matrix_balance

    n = a.shape[0]
    ab, (sc, _) = matrix_balance(a, permute=False, separate=True)
    bb = b / sc[:, None]
    norms = np.linalg.norm(bb, axis=0)
    bb = bb / np.where(norms > 0, norms, 1.0)
    blocks = [bb]
    scale = max(np.linalg.norm(ab, 2), 1e-12)
    an = ab / scale  # powers of a normalised A stay of order one
    for _ in range(n - 1):
        blocks.append(an @ blocks[-1])
    kal = np.hstack(blocks)
    sv = np.linalg.svd(kal, compute_uv=False)
    rank = int(np.sum(sv > tol * sv[0]))
    big = np.linalg.norm(np.hstack([ab, bb]), 2)
    worst, worst_eig = np.inf, 0j
    for lam in np.linalg.eigvals(ab):
        mat = np.hstack([ab - lam * np.eye(n), bb])
        smin = np.linalg.svd(mat, compute_uv=False)[-1] / big
        if smin < worst:
            worst, worst_eig = float(smin), complex(lam)
    return Controllability(n, rank, sv, worst, worst_eig)


@dataclass(frozen=True)
class Weights:
    """LQI weights by Bryson's rule: each entry is the largest acceptable value.

    ``Q = diag(1/max^2)`` on ``(vx, n, n_dot, xi, r, z_vx, z_n)`` and
    ``R = diag(1/max^2)`` on ``(F_x, delta_f)``.

    Attributes
    ----------
    speed, offset, offset_rate, heading, yaw_rate : float
        Errors in m/s, m, m/s, rad, rad/s.
    speed_integral, offset_integral : float
        Integrals of the speed error (m) and of the offset error (m*s).
    force, steer : float
        Longitudinal wheel force (N) and steer (rad) excursions.
    """

    speed: float = 0.1
    offset: float = 0.1
    offset_rate: float = 0.5
    heading: float = 0.03
    yaw_rate: float = 0.3
    speed_integral: float = 0.1
    offset_integral: float = 0.05
    force: float = 1500.0
    steer: float = 0.01

    def q(self) -> np.ndarray:
        """State weight ``Q`` (7 x 7)."""
        vals = (self.speed, self.offset, self.offset_rate, self.heading, self.yaw_rate,
                self.speed_integral, self.offset_integral)
        return np.diag([1.0 / v**2 for v in vals])

    def r(self) -> np.ndarray:
        """Input weight ``R`` (2 x 2)."""
        return np.diag([1.0 / self.force**2, 1.0 / self.steer**2])


@dataclass(frozen=True)
class DesignPoint:
    """One linearization point of the schedule and its LQI design.

    Attributes
    ----------
    speed : float
        Straight-line speed (m/s).
    x0, u0 : ndarray
        Operating state (6,) and input (4,).
    a, b, c : ndarray
        The full model of eqs. 3-5: (6, 6), (6, 4), (3, 6).
    t : ndarray, shape (4, 2)
        Map from the virtual inputs ``(F_x, delta_f)`` to ``u``.
    a_d, b_d, c_i : ndarray
        Design model: (5, 5), (5, 2), and the integrated outputs (2, 5).
    k : ndarray, shape (2, 7)
        LQI gain on ``[x_d - x_d,ref; z]``: ``(F_x, delta_f) = ff - k [e; z]``.
    poles : ndarray
        Closed-loop poles, eigenvalues of ``A_aug - B_aug K`` (1/s).
    """

    speed: float
    x0: np.ndarray
    u0: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    t: np.ndarray
    a_d: np.ndarray
    b_d: np.ndarray
    c_i: np.ndarray
    k: np.ndarray
    poles: np.ndarray

    def augmented(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the augmented design pair of eq. 8 (7 x 7, 7 x 2) that ``k`` stabilises."""
        return augment(self.a_d, self.b_d, self.c_i)


def virtual_input_map(model: SingleTrack, vx: float) -> np.ndarray:
    """Linear map ``T`` (4 x 2) from ``(F_x, delta_f)`` to ``(T_e, T_m, F_b, delta_f)``.

    A drive force ``F_x > 0`` is shared between engine and motor in proportion to their
    envelopes at ``vx`` (the allocation's rule), so ``B T`` has the wheel-force column.
    """
    env = model.envelopes(vx)
    fe, fm, ke = env["engine_force_max"], env["motor_force_max"], env["engine_gain"]
    tot = fe + fm
    t = np.zeros((4, 2))
    if tot > 0:
        if ke > 0:
            t[0, 0] = fe / tot / ke
        t[1, 0] = fm / tot / model.k_motor_drive
    else:  # no drive here: the column is the brake's (F_x < 0)
        t[2, 0] = -1.0
    t[3, 1] = 1.0
    return t


def design_point(model: SingleTrack, speed: float, weights: Weights | None = None
                 ) -> DesignPoint:
    """Linearize on a straight at constant ``speed`` and solve the LQI problem.

    Parameters
    ----------
    model : SingleTrack
        The car (its track is not used: the point is on a straight).
    speed : float
        Speed (m/s), > 0 and one the car can hold.
    weights : Weights, optional
        LQI weights.

    Raises
    ------
    InputError
        If the augmented design pair is not controllable at this speed.
    """
    w = weights or Weights()
    if not speed > 0:
        raise InputError(f"design speed must be > 0 m/s, got {speed!r}", where="speed")
    x0 = np.array([0.0, speed, 0.0, 0.0, 0.0, 0.0])
    u0 = model.straight_input(speed)
    a, b, c = model.linearize(x0, u0, kappa=0.0)
    t = virtual_input_map(model, speed)
    idx = list(DESIGN_STATES)
    a_d = a[np.ix_(idx, idx)]
    b_d = (b @ t)[idx]
    c_i = c[list(INTEGRATED_OUTPUTS)][:, idx]
    a_aug, b_aug = augment(a_d, b_d, c_i)
    ctrb = controllability(a_aug, b_aug)
    if not ctrb.controllable:
        raise InputError(f"the augmented system is not controllable at {speed:.3f} m/s "
                         f"(rank {ctrb.rank} of {ctrb.n}, PBH {ctrb.pbh_min:.2e})",
                         where="speed")
    p = solve_continuous_are(a_aug, b_aug, w.q(), w.r())
    k = np.linalg.solve(w.r(), b_aug.T @ p)
    poles = np.linalg.eigvals(a_aug - b_aug @ k)
    return DesignPoint(float(speed), x0, u0, a, b, c, t, a_d, b_d, c_i, k, poles)


@dataclass(frozen=True)
class GainSchedule:
    """LQI gains at a few speeds, linearly interpolated (clamped at the ends).

    Attributes
    ----------
    speeds : ndarray
        Design speeds (m/s), increasing.
    gains : ndarray, shape (len(speeds), 2, 7)
        The gains ``k`` of each :class:`DesignPoint`.
    points : tuple of DesignPoint
        The designs.
    """

    speeds: np.ndarray
    gains: np.ndarray
    points: tuple[DesignPoint, ...]

    @classmethod
    def design(cls, model: SingleTrack, speeds: np.ndarray,
               weights: Weights | None = None) -> GainSchedule:
        """Design the schedule at ``speeds``.

        Parameters
        ----------
        model : SingleTrack
            The car.
        speeds : ndarray
            Design speeds (m/s), each > 0; sorted and repeats dropped.
        weights : Weights, optional
            LQI weights.
        """
        sp = np.unique(np.asarray(speeds, dtype=float))
        if sp.size == 0:
            raise InputError("the gain schedule needs at least one speed", where="speeds")
        pts = tuple(design_point(model, float(v), weights) for v in sp)
        return cls(sp, np.stack([p.k for p in pts]), pts)

    def gain(self, v: float) -> np.ndarray:
        """Return the interpolated gain (2 x 7) at speed ``v``.

        Parameters
        ----------
        v : float
            Speed (m/s).
        """
        sp = self.speeds
        if v <= sp[0] or sp.size == 1:
            return self.gains[0]
        if v >= sp[-1]:
            return self.gains[-1]
        i = int(np.searchsorted(sp, v)) - 1
        w = (v - sp[i]) / (sp[i + 1] - sp[i])
        return (1 - w) * self.gains[i] + w * self.gains[i + 1]
