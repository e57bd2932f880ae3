"""The 2D DEM rotating drum: grains, parameters, filling, and the time loop.

:class:`DemSystem` holds the grains and the contact state and advances them with the numba
kernels of :mod:`drumpiv.dem.kernels`. :func:`fill_drum` deposits randomly oriented grains
into the still drum; :func:`run_drum` fills, then rotates the drum while saving states
(:mod:`drumpiv.dem.states`) and checkpoints.

Parameters and their reasons (see ``docs/dem.md``)
-------------------------------------------------
* Grain size: circumscribed radius uniform in ``[0.8, 1.2] r̄`` (the paper: 1.6–2.4 mm,
  ``r̄ = 2 mm``). Drum radius ``R = drum_radius_grains · r̄`` (default 40; the paper 150).
* Mass: a grain of radius ``r̄`` has the same mass whatever eta (the paper adjusts the density):
  the 2D density is ``density_disk_kg_m2 · π r̄² / A(eta, r̄)``.
* Normal stiffness from the target overlap under the bed's weight (:func:`stiffness_for_overlap`);
  the time step from the stiffness and the smallest effective mass at a contact
  (:func:`stable_time_step`).
* Friction grain–grain 0.2, grain–wall 0.9 (the paper); restitution 0.3 (the paper's contact
  dynamics has no restitution parameter: a low value, chosen here); ``k_t = 2/7 k_n`` and
  ``γ_t = γ_n / 2`` (LAMMPS defaults). No rolling resistance.

Running a configuration into a folder (``dem.nc``, ``summary.json``, ``profiles.csv``,
figures) and sweeps over an executor are :mod:`drumpiv.campaign.simulate`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from drumpiv.camera.drum_frame import ROTATIONS
from drumpiv.dem import kernels
from drumpiv.dem.quick_theta import quick_theta_deg
from drumpiv.dem.shapes import cross_shape, polydisperse_radii
from drumpiv.errors import DrumpivError, InputError
from drumpiv.units import rpm_to_rad_s

__all__ = [
    "DemConfig",
    "DemSystem",
    "DemBlowUp",
    "validate_config",
    "grain_density",
    "number_density_estimate",
    "bed_depth",
    "stiffness_for_overlap",
    "stable_time_step",
    "resolved_parameters",
    "fill_drum",
    "fill_steps",
    "FillState",
    "FILL_METHODS",
    "run_drum",
    "signed_omega",
    "default_chunks",
    "use_threads",
    "quick_theta_deg",
]

class DemBlowUp(DrumpivError):
    """The simulation became unphysical (NaN, grains out of the drum); message says when."""

    exit_code = 1


@dataclass(frozen=True)
class DemConfig:
    """Every parameter of a drum run (SI units; Ω is a magnitude, the sense is ``rotation``).

    ``kn_N_m`` and ``dt_s`` default to :func:`stiffness_for_overlap` and
    :func:`stable_time_step`; ``dt_s`` is then lowered so that ``save_every_s`` is a whole
    number of steps.
    """

    eta: float = 0.0
    omega_rad_s: float = rpm_to_rad_s(10.0)
    rotation: str = "cw"
    drum_radius_grains: float = 40.0
    r_mean_m: float = 2.0e-3
    size_spread: float = 0.2
    fill: float = 0.5
    revolutions: float = 1.0
    duration_s: float | None = None
    restitution: float = 0.3
    mu_gg: float = 0.2
    mu_gw: float = 0.9
    g_m_s2: float = 9.81
    density_disk_kg_m2: float = 10.0
    overlap_target: float = 0.01
    kn_N_m: float | None = None
    kt_over_kn: float = 2.0 / 7.0
    gt_over_gn: float = 0.5
    steps_per_period: float = 50.0
    dt_s: float | None = None
    skin_over_r: float = 0.4
    save_every_s: float = 1.0 / 60.0
    seed: int = 0
    settle_ke_ratio: float = 1e-4
    max_settle_s: float = 1.5
    fill_method: str = "rain"

    @property
    def R_m(self) -> float:
        return self.drum_radius_grains * self.r_mean_m

    @property
    def d_m(self) -> float:
        return 2.0 * self.r_mean_m

    def rotation_time_s(self) -> float:
        """Simulated time with the drum turning."""
        if self.duration_s is not None:
            return float(self.duration_s)
        return self.revolutions * 2.0 * math.pi / self.omega_rad_s

    def to_dict(self) -> dict:
        return asdict(self)


def signed_omega(omega_rad_s: float, rotation: str) -> float:
    """Angular velocity about +z (out of the screen, Y up): ``ccw`` is positive."""
    return omega_rad_s if rotation == "ccw" else -omega_rad_s


def default_chunks() -> int:
    """Parallel chunks of the force kernel for a new system: numba's thread count.

    Set the threads first (:func:`use_threads`, ``NUMBA_NUM_THREADS``, or ``drumpiv
    simulate --threads``). A run is bit-for-bit reproducible for a given number of chunks,
    and a resumed run keeps the chunks of its checkpoint whatever the threads.
    """
    import numba

    return int(numba.get_num_threads())


def use_threads(threads: int | None) -> int:
    """Run the kernels on ``threads`` threads (None: leave numba's setting); returns the count.

    More than numba's pool (``NUMBA_NUM_THREADS``, the cores by default) is cut to the
    pool; the chunks of a new system are set separately (``n_chunks``), so a run asked
    for N threads has the same numbers on a smaller machine.
    """
    import numba

    if threads is not None:
        if threads < 1:
            raise InputError(f"threads must be >= 1, got {threads}")
        numba.set_num_threads(min(int(threads), numba.config.NUMBA_NUM_THREADS))
    return int(numba.get_num_threads())


def grain_density(eta: float, r_mean_m: float, density_disk_kg_m2: float) -> float:
    """2D density (kg/m²) giving a grain of radius ``r̄`` the mass of the disk of radius ``r̄``."""
    return density_disk_kg_m2 * math.pi * r_mean_m**2 / cross_shape(eta, r_mean_m).area_m2


def number_density_estimate(eta: float, r_mean_m: float) -> float:
    """Grains per unit area of a settled bed (1/m²), interpolated from the paper's counts.

    The paper half-fills a drum of radius 150 r with 9 104 disks (eta = 0) and 20 707 crosses
    (eta = 0.9); that is 0.258 and 0.586 grains per r̄², interpolated linearly in eta. Used
    to size the deposit (which is trimmed to the fill afterwards) and the stiffness.
    """
    half = 0.5 * math.pi * 150.0**2
    n0, n9 = 9104 / half, 20707 / half
    return (n0 + (n9 - n0) * min(eta, 0.95) / 0.9) / r_mean_m**2


def bed_depth(fill: float, R_m: float) -> float:
    """Depth of a flat bed filling a fraction ``fill`` of the disk of radius ``R_m``.

    Solves the circular-segment area ``R² (α − sin α) / 2 = fill · π R²`` for the angle α;
    the depth is ``R (1 − cos(α/2))``.
    """
    target = 2.0 * math.pi * fill
    lo, hi = 0.0, 2.0 * math.pi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if mid - math.sin(mid) < target:
            lo = mid
        else:
            hi = mid
    return R_m * (1.0 - math.cos(0.5 * lo))


def stiffness_for_overlap(cfg: DemConfig) -> float:
    """Normal stiffness ``k_n`` (N/m) giving an overlap ``overlap_target · d`` at the bottom.

    Notes
    -----
    At the bottom of a bed of depth ``h`` the 2D pressure is ``p = n m g h`` (N/m), with
    ``n`` grains per unit area of mass ``m``; a grain carries about ``p d`` on its contacts
    below, so ``δ = p d / k_n = overlap_target · d`` gives
    ``k_n = n m g h / overlap_target``.
    """
    m = cfg.density_disk_kg_m2 * math.pi * cfg.r_mean_m**2
    n = number_density_estimate(cfg.eta, cfg.r_mean_m)
    h = bed_depth(cfg.fill, cfg.R_m)
    return n * m * cfg.g_m_s2 * h / cfg.overlap_target


def _extreme_inverse_masses(eta, r_min, r_max, rho):
    """Largest ``1/m_eff`` over normal and tangential directions at grain–grain contacts."""
    sh = cross_shape(eta, r_min)
    m = rho * sh.area_m2
    I_ = rho * sh.polar_moment_m4
    # a contact point is at most r from the centre; for a disk the normal has no lever arm
    lever_n = 0.0 if eta == 0.0 else r_min
    inv_n = 2.0 * (1.0 / m + lever_n**2 / I_)
    inv_t = 2.0 * (1.0 / m + r_min**2 / I_)
    return inv_n, inv_t


def stable_time_step(cfg: DemConfig, kn_N_m: float) -> tuple[float, float]:
    """Time step and the shortest contact oscillation period ``(dt_s, period_s)``.

    Notes
    -----
    ``ω² = max(k_n / m_eff,n , k_t / m_eff,t)``, with the smallest effective masses at a
    contact between two of the smallest grains: ``1/m_eff = 2 (1/m + r⊥²/I)``, ``r⊥ <= r``
    (an arm tip hit sideways; zero along the normal of two disks). ``dt = (2π/ω) /
    steps_per_period``; velocity Verlet is unstable beyond ``2/ω`` (period / π).
    """
    rho = grain_density(cfg.eta, cfg.r_mean_m, cfg.density_disk_kg_m2)
    r_min = (1.0 - cfg.size_spread) * cfg.r_mean_m
    inv_n, inv_t = _extreme_inverse_masses(cfg.eta, r_min, None, rho)
    omega2 = max(kn_N_m * inv_n, cfg.kt_over_kn * kn_N_m * inv_t)
    period = 2.0 * math.pi / math.sqrt(omega2)
    return period / cfg.steps_per_period, period


def resolved_parameters(cfg: DemConfig) -> tuple[float, float, int]:
    """``(kn_N_m, dt_s, steps_per_save)`` of a configuration (dt divides the save interval)."""
    kn = cfg.kn_N_m if cfg.kn_N_m is not None else stiffness_for_overlap(cfg)
    dt_max, _ = stable_time_step(cfg, kn)
    dt_req = cfg.dt_s if cfg.dt_s is not None else dt_max
    n_save = max(1, math.ceil(cfg.save_every_s / dt_req - 1e-9))
    return kn, cfg.save_every_s / n_save, n_save


def validate_config(cfg: DemConfig) -> None:
    """Refuse impossible parameters with the reason, before anything runs (InputError)."""
    if not (0.0 <= cfg.eta < 1.0):
        raise InputError(f"eta must be in [0, 1) (eta = (r - r0)/r), got {cfg.eta}")
    if not math.isfinite(cfg.omega_rad_s) or cfg.omega_rad_s < 0:
        raise InputError(
            f"the drum speed is a magnitude and must be >= 0, got {cfg.omega_rad_s:.4g} rad/s")
    if cfg.rotation not in ROTATIONS:
        raise InputError(f"rotation must be one of {ROTATIONS}, got {cfg.rotation!r}")
    if not (0.0 < cfg.fill <= 0.8):
        raise InputError(f"fill must be in (0, 0.8] (fraction of the drum area), got {cfg.fill}")
    if cfg.drum_radius_grains < 6:
        raise InputError(
            f"drum radius of {cfg.drum_radius_grains} grain radii is too small for a flow "
            "(at least 6)")
    if not (0.0 <= cfg.size_spread < 0.5):
        raise InputError(f"size spread must be in [0, 0.5), got {cfg.size_spread}")
    if not (0.0 < cfg.restitution <= 1.0):
        raise InputError(f"restitution must be in (0, 1], got {cfg.restitution}")
    if cfg.mu_gg < 0 or cfg.mu_gw < 0:
        raise InputError("friction coefficients must be >= 0")
    if cfg.r_mean_m <= 0 or cfg.density_disk_kg_m2 <= 0 or cfg.g_m_s2 < 0:
        raise InputError("grain radius and density must be > 0 and gravity >= 0")
    if cfg.fill_method not in FILL_METHODS:
        raise InputError(f"fill method must be one of {FILL_METHODS}, got {cfg.fill_method!r}")
    if cfg.save_every_s <= 0:
        raise InputError(f"save interval must be > 0, got {cfg.save_every_s}")
    if cfg.omega_rad_s == 0 and cfg.duration_s is None:
        raise InputError("a still drum (omega = 0) needs a duration in seconds, not revolutions")
    if cfg.duration_s is None and cfg.revolutions <= 0:
        raise InputError(f"revolutions must be > 0, got {cfg.revolutions}")
    if cfg.duration_s is not None and cfg.duration_s < 0:
        raise InputError(f"duration must be >= 0, got {cfg.duration_s}")
    if cfg.kn_N_m is not None and cfg.kn_N_m <= 0:
        raise InputError(f"stiffness must be > 0, got {cfg.kn_N_m}")
    if cfg.steps_per_period < 10:
        raise InputError(
            f"{cfg.steps_per_period} steps per contact period is unstable or inaccurate "
            "(velocity Verlet diverges below π; use at least 10)")
    kn = cfg.kn_N_m if cfg.kn_N_m is not None else stiffness_for_overlap(cfg)
    _, period = stable_time_step(cfg, kn)
    if cfg.dt_s is not None and cfg.dt_s > period / 10.0:
        raise InputError(
            f"time step {cfg.dt_s:.3g} s is unstable: the stiffest contact oscillates with "
            f"period {period:.3g} s, so dt must be below {period / 10:.3g} s "
            "(at least 10 steps per period)")
    # the grains must fit: the deposit below the fill level plus room to rain in
    n_est = cfg.fill * math.pi * cfg.R_m**2 * number_density_estimate(cfg.eta, cfg.r_mean_m)
    if n_est < 20:
        raise InputError(
            f"fill {cfg.fill} of a drum of {cfg.drum_radius_grains} r holds only ~{n_est:.0f} "
            "grains: too few for a flow (at least 20)")


# The system


#: systems smaller than this run their steps on one thread (same numbers: see DemSystem.advance)
SERIAL_BELOW_GRAINS = 400


@dataclass
class DemSystem:
    """Grains in a circular drum, their contacts, and the contact law.

    Build it with :meth:`create`; advance it with :meth:`advance`. All arrays are SI and in
    the drum frame (origin at the centre, Y up). ``omega_wall`` is the signed wall angular
    velocity (ccw > 0).
    """

    eta: float
    R_m: float
    x: np.ndarray
    y: np.ndarray
    angle: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    w: np.ndarray
    radius: np.ndarray
    r0: np.ndarray
    half_length: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    density_kg_m2: float
    kn: float
    dt: float
    restitution: float = 0.3
    mu_gg: float = 0.2
    mu_gw: float = 0.9
    g: float = 9.81
    kt_over_kn: float = 2.0 / 7.0
    gt_over_gn: float = 0.5
    omega_wall: float = 0.0
    skin: float = 0.0
    time_s: float = 0.0
    n_steps: int = 0
    n_rebuilds: int = 0
    n_chunks: int = 0
    _arrays: dict = field(default_factory=dict, repr=False)

    # -- construction ------------------------------------------------------------------
    @classmethod
    def create(cls, x, y, angle, radius, *, eta, R_m, kn, dt, density_kg_m2,
               vx=None, vy=None, w=None, skin=None, n_chunks=0, **law) -> DemSystem:
        """Grains of concavity ``eta`` and circumscribed radii ``radius`` at rest (by default).

        ``law`` takes ``restitution, mu_gg, mu_gw, g, kt_over_kn, gt_over_gn, omega_wall``.
        ``n_chunks`` (0: the threads) sets the parallel chunks of the force sums.
        """
        x = np.array(x, dtype=float)
        n = x.size
        radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,)).copy()
        unit = cross_shape(eta, 1.0)
        zeros = np.zeros(n)
        sysm = cls(
            eta=float(eta), R_m=float(R_m), x=x, y=np.array(y, dtype=float),
            angle=np.array(np.broadcast_to(angle, (n,)), dtype=float),
            vx=zeros.copy() if vx is None else np.array(vx, dtype=float),
            vy=zeros.copy() if vy is None else np.array(vy, dtype=float),
            w=zeros.copy() if w is None else np.array(w, dtype=float),
            radius=radius, r0=(1.0 - eta) * radius, half_length=eta * radius,
            mass=density_kg_m2 * unit.area_m2 * radius**2,
            inertia=density_kg_m2 * unit.polar_moment_m4 * radius**4,
            density_kg_m2=float(density_kg_m2), kn=float(kn), dt=float(dt),
            skin=float(0.4 * np.mean(radius) if skin is None else skin),
            n_chunks=int(n_chunks), **law,
        )
        sysm._allocate()
        sysm.rebuild()
        return sysm

    @property
    def n(self) -> int:
        return self.x.size

    @property
    def n_arms(self) -> int:
        return 1 if self.eta == 0.0 else 2

    @property
    def slots(self) -> int:
        return 1 if self.n_arms == 1 else 16

    @property
    def tips(self) -> int:
        return 1 if self.n_arms == 1 else 4

    def _allocate(self, pair_capacity: int | None = None) -> None:
        n = self.n
        A = self._arrays
        cap = pair_capacity or max(64, n * (4 if self.n_arms == 1 else 10))
        old = {k: A[k] for k in ("pair_i", "pair_j", "hist") if k in A}
        A["pair_i"] = np.zeros(cap, np.int64)
        A["pair_j"] = np.zeros(cap, np.int64)
        A["hist"] = np.zeros((cap, self.slots))
        A["tmp_i"] = np.zeros(cap, np.int64)
        A["tmp_j"] = np.zeros(cap, np.int64)
        A["tmp_hist"] = np.zeros((cap, self.slots))
        if old:  # the live pairs only (a list may be cut to a smaller capacity)
            m = min(int(A["npairs"][0]) if "npairs" in A else old["pair_i"].size, cap)
            A["pair_i"][:m] = old["pair_i"][:m]
            A["pair_j"][:m] = old["pair_j"][:m]
            A["hist"][:m] = old["hist"][:m]
        A.setdefault("npairs", np.zeros(1, np.int64))
        if "whist" not in A or A["whist"].shape[0] != n:
            A["whist"] = np.zeros((n, self.tips))
            A["xref"] = np.full(n, np.inf)
            A["yref"] = np.full(n, np.inf)
            A["fx"] = np.zeros(n)
            A["fy"] = np.zeros(n)
            A["tq"] = np.zeros(n)
            A["M"] = np.zeros((n, 4))
            A["ncont"] = np.zeros(n, np.int64)
            A["nxt"] = np.zeros(n, np.int64)
        A["acc"] = np.zeros(4)
        # counters[2] flags a step left half done by a full pair list: it survives the growth
        pending = int(A["counters"][2]) if "counters" in A else 0
        A["counters"] = np.zeros(3, np.int64)
        A["counters"][2] = pending
        # the force kernel's private rows: the result depends on their number (n_chunks),
        # fixed at creation and carried by the checkpoint, never on the threads that run them
        if self.n_chunks <= 0:
            self.n_chunks = default_chunks()
        A["work"] = np.zeros((self.n_chunks, 5, n))
        A["jbuf"] = np.zeros(512, np.int64)
        r_max = float(np.max(self.radius)) if n else 1.0
        self._cell = 2.0 * r_max + self.skin
        nc = int(math.ceil(2.0 * (self.R_m + 2 * self._cell) / self._cell))
        self._box_min = -(self.R_m + 2 * self._cell)
        A["head"] = np.zeros((nc, nc), np.int64)

    def rebuild(self) -> None:
        """Rebuild the neighbour list now (history kept for surviving pairs) and the forces."""
        self._build_now()
        self._forces(record=True)

    def _build_now(self) -> None:
        A = self._arrays
        while True:
            npn = kernels.build_pairs(self.x, self.y, self.radius, self.skin, self._box_min,
                                      self._cell, A["tmp_i"], A["tmp_j"], A["head"], A["nxt"],
                                      A["jbuf"])
            if npn >= 0:
                break
            self._allocate(2 * A["pair_i"].size)
        kernels._carry_history(A["pair_i"], A["pair_j"], int(A["npairs"][0]), A["hist"],
                               A["tmp_i"], A["tmp_j"], npn, A["tmp_hist"])
        A["pair_i"][:npn] = A["tmp_i"][:npn]
        A["pair_j"][:npn] = A["tmp_j"][:npn]
        A["hist"][:npn] = A["tmp_hist"][:npn]
        A["npairs"][0] = npn
        A["xref"][:] = self.x
        A["yref"][:] = self.y

    def _law(self):
        zeta = kernels.damping_ratio(self.restitution)
        return (self.kn, self.kt_over_kn * self.kn, zeta, self.gt_over_gn, self.mu_gg,
                self.mu_gw, self.g, self.R_m, self.omega_wall, self.dt)

    def _forces(self, record: bool) -> None:
        A = self._arrays
        kernels.compute_forces(
            self.x, self.y, self.angle, self.vx, self.vy, self.w, self.radius, self.r0,
            self.half_length, 1.0 / self.mass, 1.0 / self.inertia, self.n_arms,
            A["pair_i"], A["pair_j"], int(A["npairs"][0]), A["hist"], A["whist"],
            *self._law(), A["fx"], A["fy"], A["tq"], record, A["M"], A["ncont"], A["acc"],
            A["work"])

    # -- time loop -----------------------------------------------------------------------
    def advance(self, n_steps: int, record: bool = False) -> None:
        """Advance ``n_steps`` steps of ``dt``; with ``record`` the last step fills
        :attr:`moment_tensor`, :attr:`n_contacts`, :attr:`elastic_energy`, :attr:`wall_force`.
        """
        import numba

        A = self._arrays
        inv_m = 1.0 / self.mass
        inv_I = 1.0 / self.inertia
        # below a few hundred grains a step is shorter than the threads' two barriers cost:
        # one thread then (the chunks, so the numbers, stay the same)
        threads_before = numba.get_num_threads()
        if self.n < SERIAL_BELOW_GRAINS:
            numba.set_num_threads(1)
        try:
            self._advance(n_steps, record, A, inv_m, inv_I)
        finally:
            numba.set_num_threads(threads_before)

    def _advance(self, n_steps, record, A, inv_m, inv_I) -> None:
        done = 0
        while done < n_steps:
            A["counters"][:2] = 0  # [2] says a step was left half done by a full list
            status = kernels.advance(
                n_steps - done, record,
                self.x, self.y, self.angle, self.vx, self.vy, self.w, A["fx"], A["fy"], A["tq"],
                self.radius, self.r0, self.half_length, inv_m, inv_I, self.n_arms,
                A["pair_i"], A["pair_j"], A["npairs"], A["hist"], A["whist"], A["xref"],
                A["yref"], A["tmp_i"], A["tmp_j"], A["tmp_hist"], A["head"], A["nxt"],
                A["jbuf"], self.skin, self._box_min, self._cell, *self._law(),
                A["M"], A["ncont"], A["acc"], A["counters"], A["work"])
            steps = int(A["counters"][0])
            done += steps
            self.n_steps += steps
            self.n_rebuilds += int(A["counters"][1])
            self.time_s += steps * self.dt
            if status == kernels.STATUS_PAIRS_FULL:
                self._allocate(2 * A["pair_i"].size)

    # -- observables ---------------------------------------------------------------------
    @property
    def moment_tensor(self) -> np.ndarray:
        """``(n, 4)``: M_xx, M_xy, M_yx, M_yy (N·m) = Σ_c F_i r_j, at the last recorded step."""
        return self._arrays["M"][: self.n]

    @property
    def n_contacts(self) -> np.ndarray:
        return self._arrays["ncont"][: self.n]

    @property
    def elastic_energy(self) -> float:
        """Energy stored in the contact springs at the last recorded step (J)."""
        return float(self._arrays["acc"][0])

    @property
    def wall_force(self) -> np.ndarray:
        """Force of the grains on the wall (N, N) and their torque about the centre (N·m)."""
        return self._arrays["acc"][1:4].copy()

    def kinetic_energy(self) -> float:
        return float(0.5 * np.sum(self.mass * (self.vx**2 + self.vy**2))
                     + 0.5 * np.sum(self.inertia * self.w**2))

    def potential_energy(self) -> float:
        """Gravitational energy relative to the drum centre."""
        return float(np.sum(self.mass * self.g * self.y))

    def check_sane(self) -> str | None:
        """A reason if the state is unphysical (NaN, a grain centre outside the drum)."""
        arrs = (self.x, self.y, self.vx, self.vy, self.w, self.angle)
        if not all(np.all(np.isfinite(a)) for a in arrs):
            return "non-finite positions or velocities (NaN/inf)"
        rho = np.hypot(self.x, self.y)
        out = rho > self.R_m
        if np.any(out):
            return f"{int(out.sum())} grain(s) left the drum (centre beyond the wall)"
        return None

    def remove(self, keep: np.ndarray) -> None:
        """Keep only the grains where ``keep`` is True (contacts are rebuilt, history lost)."""
        keep = np.asarray(keep, dtype=bool)
        for name in ("x", "y", "angle", "vx", "vy", "w", "radius", "r0", "half_length",
                     "mass", "inertia"):
            setattr(self, name, getattr(self, name)[keep].copy())
        self._arrays.clear()
        self._allocate()
        self.rebuild()

    # -- checkpoint ----------------------------------------------------------------------
    def state_arrays(self) -> dict:
        """Everything needed to continue bit-for-bit (see :meth:`from_state_arrays`)."""
        A = self._arrays
        npn = int(A["npairs"][0])
        out = {k: getattr(self, k) for k in ("x", "y", "angle", "vx", "vy", "w", "radius",
                                             "r0", "half_length", "mass", "inertia")}
        out.update(pair_i=A["pair_i"][:npn], pair_j=A["pair_j"][:npn], hist=A["hist"][:npn],
                   whist=A["whist"], xref=A["xref"], yref=A["yref"], fx=A["fx"], fy=A["fy"],
                   tq=A["tq"], pair_capacity=np.int64(A["pair_i"].size))
        scal = {k: getattr(self, k) for k in ("eta", "R_m", "density_kg_m2", "kn", "dt",
                                              "restitution", "mu_gg", "mu_gw", "g",
                                              "kt_over_kn", "gt_over_gn", "omega_wall", "skin",
                                              "time_s", "n_steps", "n_rebuilds",
                                              "n_chunks")}
        out.update({f"s_{k}": np.asarray(v) for k, v in scal.items()})
        return out

    @classmethod
    def from_state_arrays(cls, d) -> DemSystem:
        scal = {k[2:]: d[k].item() for k in d if k.startswith("s_")}
        arrs = {k: np.array(d[k]) for k in ("x", "y", "angle", "vx", "vy", "w", "radius", "r0",
                                            "half_length", "mass", "inertia")}
        sysm = cls(**arrs, **scal)
        sysm.n_steps = int(sysm.n_steps)
        sysm.n_rebuilds = int(sysm.n_rebuilds)
        sysm.n_chunks = int(sysm.n_chunks)
        sysm._allocate(int(d["pair_capacity"]))
        A = sysm._arrays
        npn = d["pair_i"].size
        A["pair_i"][:npn] = d["pair_i"]
        A["pair_j"][:npn] = d["pair_j"]
        A["hist"][:npn] = d["hist"]
        A["npairs"][0] = npn
        for k in ("whist", "xref", "yref", "fx", "fy", "tq"):
            A[k][...] = d[k]
        return sysm


# Filling


def _free_sites(sysm_xy, sysm_r, R, r_new_max, rng, spacing):
    """Jittered lattice sites inside the drum clear of the existing grains' circles."""
    g = np.arange(-R, R + spacing, spacing)
    X, Y = np.meshgrid(g, g)
    X = X.ravel() + rng.uniform(-0.05, 0.05, X.size) * spacing
    Y = Y.ravel() + rng.uniform(-0.05, 0.05, Y.size) * spacing
    inside = np.hypot(X, Y) < R - 1.02 * r_new_max
    X, Y = X[inside], Y[inside]
    if sysm_xy is not None and sysm_xy[0].size:
        from scipy.spatial import cKDTree

        tree = cKDTree(np.column_stack(sysm_xy))
        d, _ = tree.query(np.column_stack([X, Y]))
        ok = d > (np.max(sysm_r) + r_new_max) * 1.02
        X, Y = X[ok], Y[ok]
    order = rng.permutation(X.size)
    return X[order], Y[order]


#: how the drum is filled (``DemConfig.fill_method``): "rain" batches of grains from a loose
#: lattice of circumscribed circles; "layers" every grain placed at once without overlap of
#: its true shape, layer by layer from the bottom (:mod:`drumpiv.dem._deposit`)
FILL_METHODS = ("rain", "layers")
#: simulated seconds per step of the filling: its settling is checked, its progress reported
#: and its checkpoints written between these, so they are the same with or without a stop
FILL_CHUNK_S = 0.05


@dataclass
class FillState:
    """Where a filling stands, beyond its :class:`DemSystem`: what a checkpoint needs.

    ``stage`` goes "place" → "fall" (→ "place" … while grains are left) → "settle" →
    "trim" → "resettle" → "done". ``radii`` and ``angles`` are the grains drawn at the
    start (placed in that order); ``rng_state`` is the JSON of the random generator's state,
    so a resumed filling draws the same sites.
    """

    stage: str
    n_total: int
    radii: np.ndarray
    angles: np.ndarray
    rng_state: str
    placed: int = 0
    no_room: int = 0
    steps_left: int = 0
    t_end_s: float = 0.0
    n_rounds: int = 0

    def meta(self) -> dict:
        return {"fill_stage": self.stage, "fill_n_total": self.n_total,
                "fill_rng_state": self.rng_state, "fill_placed": self.placed,
                "fill_no_room": self.no_room, "fill_steps_left": self.steps_left,
                "fill_t_end_s": self.t_end_s, "fill_n_rounds": self.n_rounds}

    def arrays(self) -> dict:
        return {"fill_radii": self.radii, "fill_angles": self.angles}

    @classmethod
    def from_checkpoint(cls, arrays: dict, meta: dict) -> FillState:
        return cls(stage=str(meta["fill_stage"]), n_total=int(meta["fill_n_total"]),
                   radii=np.array(arrays["fill_radii"]), angles=np.array(arrays["fill_angles"]),
                   rng_state=str(meta["fill_rng_state"]), placed=int(meta["fill_placed"]),
                   no_room=int(meta["fill_no_room"]), steps_left=int(meta["fill_steps_left"]),
                   t_end_s=float(meta["fill_t_end_s"]), n_rounds=int(meta["fill_n_rounds"]))

    def fraction(self) -> float:
        """A rough share of the filling done (placing and falling count 60 %, settling 40 %)."""
        base = {"place": 0.0, "fall": 0.0, "settle": 0.6, "trim": 0.9, "resettle": 0.9,
                "done": 1.0}[self.stage]
        if self.stage in ("place", "fall"):
            return 0.6 * self.placed / max(self.n_total, 1)
        return base


def fill_drum(cfg: DemConfig, progress: Callable[[str, float], None] | None = None,
              n_chunks: int | None = None) -> DemSystem:
    """Deposit randomly oriented grains into the still drum up to ``cfg.fill``.

    Two ways (``cfg.fill_method``), then the same settling and trim:

    * ``"rain"``: grains rain in batches from loose random sites (a jittered lattice of
      circumscribed circles, clear of the grains already in) and fall for ``√(4R/g)``.
      A lattice holds 0.165 grains per r̄²; a settled bed of η = 0.9 crosses 0.586, so
      crosses need many batches, each a fall across the whole drum.
    * ``"layers"``: every grain is placed at once without overlap of its true shape (random
      sequential placement in layers from the wall up, :mod:`drumpiv.dem._deposit`) and
      falls the short way to its place (``√(2 h / g)``, h the deposit's height); what does
      not fit (η ≈ 0.5 at 150 r) goes in a second round on the fallen bed.

    The deposit is made ~8 % too large; it settles until the kinetic energy per grain is
    below ``settle_ke_ratio · m g d`` (or ``max_settle_s``), the grains above the fill level
    (a flat bed of area ``fill · π R²``) are removed and the rest settled again.

    ``n_chunks`` fixes the parallel chunks of the force kernel (default: the threads,
    :func:`default_chunks`); the deposit depends on it at rounding level only. For a
    filling that can be checkpointed and resumed, see :func:`fill_steps`.

    Returns
    -------
    DemSystem
        Settled, with ``omega_wall = 0``; ``n_steps`` counts every step of the filling.
    """
    sysm = None
    for sysm, fs in fill_steps(cfg, n_chunks=n_chunks):  # noqa: B007  (the last one is it)
        if progress is not None and fs.stage in ("fall", "done") and fs.steps_left == 0:
            progress("filling" if fs.stage != "done" else "settled",
                     1.0 if fs.stage == "done" else fs.placed / fs.n_total)
    return sysm


def fill_steps(cfg: DemConfig, *, n_chunks: int | None = None, state: FillState | None = None,
               system: DemSystem | None = None):
    """The filling of :func:`fill_drum` one chunk (``FILL_CHUNK_S``) at a time.

    Yields ``(system, state)`` after every chunk of steps, the last time with
    ``state.stage == "done"``; between two yields the caller may checkpoint
    (``system.state_arrays()``, ``state.arrays()``, ``state.meta()``). Given the ``state``
    and ``system`` of such a checkpoint it goes on bit for bit.
    """
    import json

    validate_config(cfg)
    R = cfg.R_m
    kn, dt, _ = resolved_parameters(cfg)
    rho = grain_density(cfg.eta, cfg.r_mean_m, cfg.density_disk_kg_m2)
    r_max = (1.0 + cfg.size_spread) * cfg.r_mean_m
    spacing = 2.05 * r_max
    law = {"restitution": cfg.restitution, "mu_gg": cfg.mu_gg, "mu_gw": cfg.mu_gw,
           "g": cfg.g_m_s2, "kt_over_kn": cfg.kt_over_kn, "gt_over_gn": cfg.gt_over_gn,
           "omega_wall": 0.0}
    skin = cfg.skin_over_r * cfg.r_mean_m
    g = max(cfg.g_m_s2, 1e-9)
    n_fall_rain = max(1, int(math.sqrt(4.0 * R / g) / dt))
    m_ref = cfg.density_disk_kg_m2 * math.pi * cfg.r_mean_m**2
    ke_ref = m_ref * cfg.g_m_s2 * cfg.d_m
    chunk = max(1, int(FILL_CHUNK_S / dt))
    if state is None:
        rng = np.random.default_rng(cfg.seed)
        n_total = int(round(1.08 * cfg.fill * math.pi * R**2
                            * number_density_estimate(cfg.eta, cfg.r_mean_m)))
        radii = polydisperse_radii(n_total, cfg.r_mean_m, rng, cfg.size_spread)
        angles = rng.uniform(0.0, 2.0 * math.pi, n_total)
        state = FillState(stage="place", n_total=n_total, radii=radii, angles=angles,
                          rng_state="")
        sysm = None
    else:
        rng = np.random.default_rng()
        rng.bit_generator.state = json.loads(state.rng_state)
        sysm = system
    fs = state

    def keep_rng():
        fs.rng_state = json.dumps(rng.bit_generator.state)

    keep_rng()
    while fs.stage != "done":
        if fs.stage == "place":
            n_left = fs.n_total - fs.placed
            if cfg.fill_method == "layers":
                from drumpiv.dem._deposit import place_in_layers

                sl = slice(fs.placed, fs.n_total)
                old = None if sysm is None else (sysm.x, sysm.y, sysm.radius, sysm.angle)
                X, Y = place_in_layers(R, fs.radii[sl], fs.angles[sl], cfg.eta, rng,
                                       existing=old)
                ok = np.isfinite(X)
                k = int(np.argmin(ok)) if not ok.all() else ok.size  # in order: a prefix
                X, Y = X[:k], Y[:k]
            else:
                xy = None if sysm is None else (sysm.x, sysm.y)
                X, Y = _free_sites(xy, None if sysm is None else sysm.radius, R, r_max, rng,
                                   spacing)
                k = min(X.size, n_left)
            if k == 0:
                if sysm is None:
                    raise InputError("no room to place grains in the drum")
                fs.no_room += 1
                if fs.no_room > 2:  # the drum is full to the top: the deposit is what fits
                    fs.stage = "settle"
                    fs.t_end_s = sysm.time_s + cfg.max_settle_s
                else:  # let the bed compact and make room
                    fs.stage, fs.steps_left = "fall", n_fall_rain
                keep_rng()
                continue
            fs.no_room = 0
            sl = slice(fs.placed, fs.placed + k)
            vx0 = rng.normal(0.0, 0.01, k) * math.sqrt(cfg.g_m_s2 * cfg.d_m)
            if sysm is None:
                sysm = DemSystem.create(X[:k], Y[:k], fs.angles[sl], fs.radii[sl], eta=cfg.eta,
                                        R_m=R, kn=kn, dt=dt, density_kg_m2=rho, vx=vx0,
                                        skin=skin, n_chunks=n_chunks or 0, **law)
            else:
                _append_grains(sysm, X[:k], Y[:k], fs.angles[sl], fs.radii[sl], vx0)
            fs.placed += k
            fs.n_rounds += 1
            if cfg.fill_method == "layers":
                # the highest new grain falls at most to the wall: the time of that fall,
                # with a margin for the grains it lands on to give way
                h = float(np.max(Y[:k])) + R
                fs.steps_left = max(1, int(1.5 * math.sqrt(2.0 * h / g) / dt))
            else:
                fs.steps_left = n_fall_rain
            fs.stage = "fall"
            keep_rng()
        elif fs.stage == "fall":
            m = min(chunk, fs.steps_left)
            sysm.advance(m)
            fs.steps_left -= m
            if fs.steps_left == 0:
                bad = sysm.check_sane()
                if bad:
                    raise DemBlowUp(f"the deposit blew up while falling: {bad}")
                if fs.placed < fs.n_total:
                    fs.stage = "place"
                else:
                    fs.stage = "settle"
                    fs.t_end_s = sysm.time_s + cfg.max_settle_s
            yield sysm, fs
        elif fs.stage in ("settle", "resettle"):
            sysm.advance(chunk)
            bad = sysm.check_sane()
            if bad:
                raise DemBlowUp(f"the deposit blew up while settling: {bad}")
            if (sysm.kinetic_energy() / sysm.n < cfg.settle_ke_ratio * ke_ref
                    or sysm.time_s >= fs.t_end_s):
                fs.stage = "trim" if fs.stage == "settle" else "done"
            yield sysm, fs
        elif fs.stage == "trim":
            # trim to the fill level: grains whose centre is above the flat surface go
            y_surf = -R + bed_depth(cfg.fill, R)
            keep = sysm.y <= y_surf
            if np.count_nonzero(keep) < 20:
                raise InputError("the deposit holds fewer than 20 grains below the fill level")
            steps, rebuilds = sysm.n_steps, sysm.n_rebuilds
            sysm.remove(keep)
            sysm.n_steps, sysm.n_rebuilds = steps, rebuilds
            fs.stage = "resettle"
            fs.t_end_s = sysm.time_s + 0.5 * cfg.max_settle_s
    yield sysm, fs

def _append_grains(sysm: DemSystem, X, Y, angles, radii, vx0) -> None:
    unit = cross_shape(sysm.eta, 1.0)
    add = {"x": X, "y": Y, "angle": angles, "vx": vx0, "vy": np.zeros_like(X),
           "w": np.zeros_like(X), "radius": radii, "r0": (1.0 - sysm.eta) * radii,
           "half_length": sysm.eta * radii,
           "mass": sysm.density_kg_m2 * unit.area_m2 * radii**2,
           "inertia": sysm.density_kg_m2 * unit.polar_moment_m4 * radii**4}
    for k, v in add.items():
        setattr(sysm, k, np.concatenate([getattr(sysm, k), np.asarray(v, dtype=float)]))
    # carry old pair history (indices of the old grains are unchanged), then rebuild
    A = sysm._arrays
    old = {k: A[k] for k in ("pair_i", "pair_j", "hist", "npairs", "whist")}
    A.clear()
    sysm._allocate(old["pair_i"].size)
    npn = int(old["npairs"][0])
    A["pair_i"][:npn] = old["pair_i"][:npn]
    A["pair_j"][:npn] = old["pair_j"][:npn]
    A["hist"][:npn] = old["hist"][:npn]
    A["npairs"][0] = npn
    A["whist"][: old["whist"].shape[0]] = old["whist"]
    sysm.rebuild()


# A minimal free-surface angle (the full analysis is drumpiv.dem.analysis)


# A whole run: fill, rotate, save states, checkpoint

STATES_FILE = "dem.nc"
CHECKPOINT_FILE = "checkpoint.npz"
#: the states file as it was at the last checkpoint: a process killed while appending to an
#: HDF5 file can leave it unreadable ("bad object header"), and resuming needs the states
STATES_BACKUP_FILE = "dem.nc.checkpoint"


def _backup_states(nc_path, backup_path) -> None:
    """Copy the (flushed) states file beside itself, atomically (copy, then rename)."""
    import os
    import shutil

    tmp = str(backup_path) + ".tmp"
    shutil.copyfile(nc_path, tmp)
    os.replace(tmp, backup_path)


def _states_readable(nc_path) -> bool:
    import xarray as xr

    try:
        ds = xr.open_dataset(nc_path, engine="h5netcdf")
    except Exception:  # noqa: BLE001  any reason it cannot be read: fall back to the copy
        return False
    ds.close()
    return True


@dataclass
class RunInfo:
    """What :func:`run_drum` did (all counts include the filling)."""

    n_grains: int
    n_steps: int
    n_fill_steps: int
    n_rebuilds: int
    n_states: int
    dt_s: float
    kn_N_m: float
    wall_s: float
    fill_wall_s: float
    rotation_wall_s: float
    particle_steps_per_s: float
    states_path: str
    resumed: bool = False
    n_threads: int = 1
    n_chunks: int = 1
    #: whether the states went to ``states_path`` (``save_states``); without, the path is ""
    states_saved: bool = True
    #: the run's own analysis (:class:`drumpiv.dem.online.OnlineAnalysis`), or None
    analysis: object | None = None
    #: wall seconds the online analysis took (left out of ``rotation_wall_s``)
    analysis_wall_s: float = 0.0


#: Fields added to DemConfig since checkpoints were first written, with the value a
#: checkpoint without them was run with: such a checkpoint still resumes.
_ADDED_FIELDS = {"fill_method": "rain"}


def _same_config(saved: str | None, cfg: DemConfig) -> bool:
    """Whether a checkpoint's stored configuration is ``cfg`` (fields added later compare at
    the value the older code used)."""
    import json

    if saved is None:
        return False
    if saved == _config_json(cfg):
        return True
    old = json.loads(saved)
    for name, value in _ADDED_FIELDS.items():
        old.setdefault(name, value)
    return json.dumps(old, sort_keys=True) == _config_json(cfg)


def _config_json(cfg: DemConfig) -> str:
    """The configuration as the checkpoint stores it; float fields given as ints (a drum of
    ``8`` grain radii from Python, ``8.0`` from the command line) compare equal."""
    import dataclasses
    import json

    d = cfg.to_dict()
    for f in dataclasses.fields(cfg):
        v = d[f.name]
        if str(f.type).startswith("float") and isinstance(v, int) and not isinstance(v, bool):
            d[f.name] = float(v)
    return json.dumps(d, sort_keys=True)


def run_attrs(cfg: DemConfig, sysm: DemSystem, kn: float, dt: float) -> dict:
    """Attributes of ``dem.nc`` (the analysis reads these)."""
    return {
        "eta": cfg.eta, "omega_rad_s": cfg.omega_rad_s, "rotation": cfg.rotation,
        "omega_signed_rad_s": signed_omega(cfg.omega_rad_s, cfg.rotation),
        "R_m": cfg.R_m, "g_m_s2": cfg.g_m_s2, "mu_gg": cfg.mu_gg, "mu_gw": cfg.mu_gw,
        "restitution": cfg.restitution, "kn_N_m": kn, "kt_N_m": cfg.kt_over_kn * kn,
        "dt_s": dt, "density_kg_m2": sysm.density_kg_m2, "seed": cfg.seed, "fill": cfg.fill,
        "r_mean_m": cfg.r_mean_m, "d_m": cfg.d_m, "size_spread": cfg.size_spread,
        "drum_radius_grains": cfg.drum_radius_grains, "save_every_s": cfg.save_every_s,
        "n_grains": sysm.n, "shape": "disk" if cfg.eta == 0 else "cross of two capsules",
        "source": "drumpiv.dem (soft-contact DEM, velocity Verlet)",
    }


def _static(sysm: DemSystem) -> dict:
    return {"radius_m": sysm.radius, "r0_m": sysm.r0, "mass_kg": sysm.mass,
            "inertia_kg_m2": sysm.inertia}


def _grains(sysm: DemSystem) -> dict:
    M = sysm.moment_tensor
    return {"x_m": sysm.x, "y_m": sysm.y, "angle_rad": sysm.angle, "vx_m_s": sysm.vx,
            "vy_m_s": sysm.vy, "omega_rad_s": sysm.w, "M_xx": M[:, 0], "M_xy": M[:, 1],
            "M_yx": M[:, 2], "M_yy": M[:, 3], "n_contacts": sysm.n_contacts}


def _checkpointed_fill(cfg, ck_path, ck, *, n_chunks, progress, checkpoint_every_s):
    """:func:`fill_steps` with a checkpoint every ``checkpoint_every_s`` of wall time.

    ``ck`` is a fill checkpoint ``(arrays, meta)`` to go on from, or None. Returns the settled
    system and the wall time the filling took in earlier sessions. The checkpoints fall
    between the filling's chunks, which are the same with or without them, so a resumed
    filling is bit for bit the one run in one go.
    """
    from drumpiv.dem import states as st

    t0 = time.perf_counter()
    if ck is None:
        gen = fill_steps(cfg, n_chunks=n_chunks)
        wall_before = 0.0
    else:
        arrays, meta = ck
        fs0 = FillState.from_checkpoint(arrays, meta)
        sys0 = None if "x" not in arrays else DemSystem.from_state_arrays(
            {k: v for k, v in arrays.items() if not k.startswith("fill_")})
        gen = fill_steps(cfg, state=fs0, system=sys0)
        wall_before = float(meta["fill_wall_s"])
    last_ck = time.perf_counter()
    sysm = None
    for sysm, fs in gen:
        now = time.perf_counter()
        if progress is not None:
            progress("filling", {"fraction": fs.fraction(), "time_s": 0.0, "revolutions": 0.0,
                                 "stage": fs.stage, "n_placed": fs.placed,
                                 "n_total": fs.n_total, "n_grains": sysm.n,
                                 "fill_time_s": sysm.time_s,
                                 "wall_s": wall_before + now - t0})
        if fs.stage != "done" and now - last_ck > checkpoint_every_s:
            st.write_checkpoint(ck_path, {**sysm.state_arrays(), **fs.arrays()},
                                {"config": _config_json(cfg), "phase": "fill", **fs.meta(),
                                 "fill_wall_s": wall_before + now - t0})
            last_ck = time.perf_counter()
    return sysm, wall_before


def run_drum(
    cfg: DemConfig,
    out_dir,
    *,
    progress: Callable[[str, dict], None] | None = None,
    checkpoint_every_s: float = 60.0,
    resume: bool = False,
    threads: int | None = None,
    initial: DemSystem | None = None,
    save_states: bool = True,
    online_analysis: bool | dict = False,
) -> RunInfo:
    """Fill the drum, turn it for ``cfg.revolutions`` (or ``cfg.duration_s``), save states.

    Parameters
    ----------
    cfg : DemConfig
        The run; validated first (:func:`validate_config`), so impossible parameters are
        refused before anything runs.
    out_dir : path
        Receives ``dem.nc`` (states every ``cfg.save_every_s``, see :mod:`drumpiv.dem.states`;
        not with ``save_states=False``), ``checkpoint.npz`` (every ``checkpoint_every_s`` of
        wall time, during the filling as during the rotation, and at the end) and, with
        ``online_analysis``, ``states.csv`` (rewritten at every checkpoint).
    progress : callable, optional
        ``progress(phase, info)`` with ``phase`` "filling" or "rotating" and ``info`` holding
        ``fraction, time_s, revolutions, n_grains, wall_s``; while filling also ``stage,
        n_placed, n_total, fill_time_s``; while rotating also ``revolutions_total,
        duration_s, particle_steps_per_s, eta_s`` (the wall time left, from this session's
        pace).
    resume : bool
        Continue from ``checkpoint.npz`` if present, whether written during the filling or
        the rotation (bit-for-bit the uninterrupted run); the configuration must be the
        same.
    threads : int, optional
        Threads of the kernels (default: numba's, the cores). A new run cuts its force sums
        into that many chunks and is bit-for-bit reproducible for it; a resumed run keeps
        the chunks of its checkpoint, so it equals the uninterrupted run on any threads.
        numba's thread count is set back to what it was when the run returns.
    initial : DemSystem, optional
        A settled drum (from :func:`fill_drum` of the same ``cfg``) to turn instead of
        filling one; it is copied, not changed. Benches use it to start several codes or
        thread counts from one deposit.
    save_states : bool
        Write the states to ``dem.nc`` (renders need them). Without, the run keeps only its
        checkpoint (and, with ``online_analysis``, its analysis): a long run whose
        ``dem.nc`` would be too large to move goes on from ``checkpoint.npz`` alone.
    online_analysis : bool or dict
        Analyse each state as it is made (:class:`drumpiv.dem.online.OnlineAnalysis`; a
        dict gives its settings): the per-state table and the per-layer sums go into every
        checkpoint, ``states.csv`` is written beside it, and ``RunInfo.analysis`` gives the
        same :class:`~drumpiv.dem.analysis.DemAnalysis` as the analysis of ``dem.nc``. A
        resumed run takes the sums up from its checkpoint (or, from a checkpoint without
        them, from the states of ``dem.nc``); a checkpoint's sums are carried on even when
        not asked for, since without the states they could not be made again.

    Returns
    -------
    RunInfo

    Raises
    ------
    DemBlowUp
        NaN or grains out of the drum; ``dem.nc`` keeps the good states, ``checkpoint.npz`` the
        last good checkpoint.
    """
    import numba

    # numba's thread count is the process's: a run asked for N threads gives it back after,
    # or every later run of the process (a notebook, a test suite) would get N threads and,
    # as a new system's chunks follow the threads, other numbers
    threads_before = numba.get_num_threads()
    try:
        return _run_drum(cfg, out_dir, progress=progress, checkpoint_every_s=checkpoint_every_s,
                         resume=resume, threads=threads, initial=initial,
                         save_states=save_states, online_analysis=online_analysis)
    finally:
        numba.set_num_threads(threads_before)


def _run_drum(cfg, out_dir, *, progress, checkpoint_every_s, resume, threads, initial,
              save_states, online_analysis):
    """:func:`run_drum`, on the threads it asks for (the caller restores numba's count)."""
    from pathlib import Path

    from drumpiv.dem import states as st
    from drumpiv.dem.online import STATE_TABLE_FILE, OnlineAnalysis

    validate_config(cfg)
    n_threads = use_threads(threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nc_path = out / STATES_FILE
    ck_path = out / CHECKPOINT_FILE
    kn, dt, n_save = resolved_parameters(cfg)
    n_blocks = max(1, int(round(cfg.rotation_time_s() / cfg.save_every_s)))
    omega_s = signed_omega(cfg.omega_rad_s, cfg.rotation)
    # the time and drum angle of every state the run will make, with the loop's arithmetic:
    # the online analysis decides its averaging window from them before the first state
    plan_t = [(b + 1) * cfg.save_every_s for b in range(n_blocks)]
    plan_angle = [omega_s * t for t in plan_t]
    settings = online_analysis if isinstance(online_analysis, dict) else None
    t0 = time.perf_counter()
    resumed = False
    bak_path = out / STATES_BACKUP_FILE
    ck = st.read_checkpoint(ck_path) if resume and ck_path.exists() else None
    if ck is not None and not _same_config(ck[1].get("config"), cfg):
        raise InputError(
            f"cannot resume: {ck_path} was written by a different configuration "
            "(same eta, omega, seed, drum... are needed); remove it or drop --resume")
    in_fill = ck is not None and ck[1].get("phase") == "fill"
    online = None
    if ck is not None and not in_fill:
        # the rotation goes on from the checkpoint alone: dem.nc, when there is one, is
        # taken up where the checkpoint left it, and is not needed
        arrays, meta = ck
        sysm = DemSystem.from_state_arrays(arrays)
        block0 = int(meta["block"])
        n_fill = int(meta["n_fill_steps"])
        wall_before = float(meta["wall_s"])
        fill_wall = float(meta["fill_wall_s"])
        rot_wall_before = float(meta["rotation_wall_s"])
        rot_steps_before = int(meta["rotation_particle_steps"])
        # older checkpoints were all written beside their states
        written = bool(meta.get("states_written", True))
        states_ok = False
        if written and (nc_path.exists() or bak_path.exists()):
            states_ok = nc_path.exists() and _states_readable(nc_path)
            if not states_ok and bak_path.exists() and _states_readable(bak_path):
                # killed while appending (a lost worker): the copy made at the checkpoint
                import shutil

                shutil.copyfile(bak_path, nc_path)
                states_ok = True
        if OnlineAnalysis.in_checkpoint(arrays, meta):
            # carried on even if not asked for: dropped, they could not be made again
            # without the states (a run without dem.nc would lose its analysis)
            online = OnlineAnalysis.from_checkpoint(arrays, meta, cfg, sysm, plan_t,
                                                    plan_angle)
        elif online_analysis:
            if states_ok and int(meta["n_saved"]) == block0:
                # a checkpoint of a run without its own analysis (older code): its sums
                # from the states it saved, read before the writer opens the file again
                online = OnlineAnalysis.for_run(cfg, sysm, plan_t, plan_angle, settings)
                with st.read_states(nc_path) as ds:
                    online.replay(ds, block0)
            else:
                import warnings

                warnings.warn(f"{ck_path} holds no analysis and the states before it are not "
                              "all in dem.nc: the run goes on without its own analysis",
                              stacklevel=3)
        writer = None
        if save_states and states_ok:
            writer = st.StateWriter(nc_path, _static(sysm), {},
                                    resume_at=int(meta["n_saved"]))
        elif save_states:
            # no readable states before the checkpoint (a run killed by an older version,
            # without the copy; a folder brought from a machine without its dem.nc; a run
            # that went on without states): the states go on from the checkpoint in a new
            # file. The averages start at one revolution anyway. The loss is in the attrs.
            attrs = run_attrs(cfg, sysm, kn, dt)
            if block0 > 0:
                import warnings

                lost_s = block0 * cfg.save_every_s
                why = "could not be read" if nc_path.exists() else "is not there"
                warnings.warn(f"{nc_path} {why}: the states before t = {lost_s:.4g} s are "
                              "lost; continuing from the checkpoint in a new file",
                              stacklevel=3)
                attrs["states_lost_before_s"] = lost_s
            writer = st.StateWriter(nc_path, _static(sysm), attrs)
        resumed = True
        rotation_resumed = True
    else:
        rotation_resumed = False
        if initial is None:
            sysm, fill_wall_before = _checkpointed_fill(
                cfg, ck_path, ck if in_fill else None, n_chunks=threads or n_threads,
                progress=progress, checkpoint_every_s=checkpoint_every_s)
            resumed = in_fill
        else:
            fill_wall_before = 0.0
            arrays = initial.state_arrays()
            arrays["s_n_chunks"] = np.asarray(threads or n_threads)
            sysm = DemSystem.from_state_arrays(arrays)
        sysm.omega_wall = omega_s
        sysm.time_s = 0.0
        n_fill = sysm.n_steps
        block0 = 0
        fill_wall = fill_wall_before + time.perf_counter() - t0
        wall_before = fill_wall_before  # the wall time of earlier sessions of the filling
        rot_wall_before = 0.0
        rot_steps_before = 0
        if save_states:
            writer = st.StateWriter(nc_path, _static(sysm), run_attrs(cfg, sysm, kn, dt))
        else:
            writer = None
            # states left by an earlier run in this folder are not this run's
            for stale in (nc_path, bak_path):
                stale.unlink(missing_ok=True)
        if online_analysis:
            online = OnlineAnalysis.for_run(cfg, sysm, plan_t, plan_angle, settings)
    t_rot = time.perf_counter()
    ana_before = online.wall_s if online is not None else 0.0

    def analysis_wall():  # this session's online analysis, left out of the rotation's time
        return online.wall_s - ana_before if online is not None else 0.0

    def meta(block):
        now = time.perf_counter()
        return {"config": _config_json(cfg), "block": block,
                "n_saved": writer.n_saved if writer is not None else 0,
                "states_written": writer is not None,
                "n_fill_steps": n_fill, "wall_s": wall_before + now - t0,
                "fill_wall_s": fill_wall,
                "rotation_wall_s": rot_wall_before + now - t_rot - analysis_wall(),
                "rotation_particle_steps": rot_steps_before
                + (block - block0) * n_save * sysm.n}

    def checkpoint(block):
        nonlocal writer
        if writer is not None:
            # A copy of the states as they are at this checkpoint, for a process killed
            # while appending (the HDF5 file can then not be read). Copied closed: a copy of
            # an open file, even flushed, was unreadable. The copy comes first: if the
            # process dies between the two, it holds more states than the checkpoint says,
            # and resuming cuts them.
            n_saved = writer.n_saved
            writer.close()
            _backup_states(nc_path, bak_path)
            writer = st.StateWriter(nc_path, _static(sysm), {}, resume_at=n_saved)
        arrays, m = sysm.state_arrays(), meta(block)
        if online is not None:
            # one file, written atomically: the sums are always those of the solver state
            arrays.update(online.arrays())
            m.update(online.meta())
        st.write_checkpoint(ck_path, arrays, m)
        if online is not None:
            online.write_table(out / STATE_TABLE_FILE)

    if not rotation_resumed:
        checkpoint(0)
    last_ck = time.perf_counter()
    period = 2.0 * math.pi / cfg.omega_rad_s if cfg.omega_rad_s > 0 else math.inf
    try:
        for b in range(block0, n_blocks):
            sysm.advance(n_save, record=True)
            t_state = (b + 1) * cfg.save_every_s
            bad = sysm.check_sane()
            if bad:
                where = (f"The states before are in {nc_path}; the last" if writer is not None
                         else "The last")
                raise DemBlowUp(
                    f"the run blew up at t = {t_state:.4g} s of rotation: {bad}. {where} good "
                    f"checkpoint is {ck_path} (a smaller time step, --steps-per-period, or a "
                    "softer contact may help)")
            wf = sysm.wall_force
            grains = _grains(sysm)
            extra = {"wall_fx_N": wf[0], "wall_fy_N": wf[1], "wall_torque_N_m": wf[2],
                     "kinetic_energy_J": sysm.kinetic_energy()}
            if writer is not None:
                writer.append(t_state, omega_s * t_state, grains, extra)
            if online is not None:
                online.add_state(t_state, omega_s * t_state, grains, extra)
            if progress is not None:
                now = time.perf_counter()
                rot_wall = rot_wall_before + now - t_rot - analysis_wall()
                rot_steps = rot_steps_before + (b + 1 - block0) * n_save * sysm.n
                progress("rotating", {
                    "fraction": (b + 1) / n_blocks, "time_s": t_state,
                    "revolutions": t_state / period, "n_grains": sysm.n,
                    "revolutions_total": cfg.rotation_time_s() / period,
                    "duration_s": cfg.rotation_time_s(), "wall_s": wall_before + now - t0,
                    "particle_steps_per_s": rot_steps / rot_wall if rot_wall > 0 else 0.0,
                    "eta_s": (now - t_rot) / (b + 1 - block0) * (n_blocks - b - 1)})
            if time.perf_counter() - last_ck > checkpoint_every_s:
                checkpoint(b + 1)
                last_ck = time.perf_counter()
        checkpoint(n_blocks)
    finally:
        if writer is not None:
            writer.close()
    m = meta(n_blocks)
    rot_wall = m["rotation_wall_s"]
    return RunInfo(
        n_grains=sysm.n, n_steps=sysm.n_steps, n_fill_steps=n_fill, n_rebuilds=sysm.n_rebuilds,
        n_states=writer.n_saved if writer is not None else n_blocks, dt_s=dt, kn_N_m=kn,
        wall_s=m["wall_s"], fill_wall_s=fill_wall, rotation_wall_s=rot_wall,
        particle_steps_per_s=m["rotation_particle_steps"] / rot_wall if rot_wall > 0 else 0.0,
        states_path=str(nc_path) if writer is not None else "", resumed=resumed,
        n_threads=n_threads, n_chunks=sysm.n_chunks, states_saved=writer is not None,
        analysis=online, analysis_wall_s=online.wall_s if online is not None else 0.0)
