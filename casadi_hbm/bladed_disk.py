"""The lumped bladed disk of the paper (Section 4, Table 1) and its cyclic-symmetry reduction.

Each sector has 4 one-dimensional DOFs in the order tip, middle, root, disk (global DOF
``4*j + d`` in the full model).  Springs with a viscous damper in parallel: tip-middle,
middle-root, root-disk (the blade-root joint, in parallel with the Jenkins contact on
``x_root - x_disk``), disk_j-disk_{j+1} (cyclic) and disk-ground.  The excitation
``E0 cos(w t + 2 pi j EO/Nb)`` acts on the middle DOF of blade j, the normal load is
``N0 + A0 cos(w t + 2 pi j EO/Nb)`` (Eq. 19; the fluctuation travels with the excitation).

Cyclic reduction (docs/model.md): for the tuned disk the response is a travelling wave,
``x_{j+1}(t) = x_j(t + T*EO/Nb)``, so one sector carries it and harmonic h sees the disk-disk
coupling of nodal diameter h*EO: ``k_d*(2 - 2 cos(2 pi h EO/Nb))`` (and the same for c_d).
The full and the cyclic residuals sample the friction law at the same instants only when Nt
is a multiple of Nb/gcd(Nb, EO) (e.g. 240 for 30 sectors); otherwise they differ by the AFT's
time-discretisation error (about 1e-4 relative at Nt = 256).

Mistuning (full model only): ``blade_stiffness_dev`` gives one fraction delta_j per blade; blade
j's springs k_tip and k_middle become ``(1 + delta_j) k`` (the dampers are unchanged), and
``blade_mass_dev`` scales blade j's masses m_tip, m_middle, m_root the same way.  The root joint,
the contact and the disk stay tuned.  A mistuned disk is not cyclically symmetric, so
``system("cyclic")`` refuses it; :meth:`BladedDisk.mistuned` draws the deviations from a seeded
normal distribution.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
import scipy.linalg as sla

from ._validate import check_int, check_real
from .system import Contact, Forcing, MechanicalSystem, check_contact_param

TIP, MIDDLE, ROOT, DISK = range(4)
DOF_NAMES = ("tip", "middle", "root", "disk")

CONTACTS = ("jenkins", "friction2d")
"""The root-joint contacts :class:`BladedDisk` builds (its field ``contact``)."""

F_RANGE_HZ = (545.0, 556.0)
"""The default frequency range, Hz: the window of the paper's figures around the ND1 resonance
of the Table 1 disk (its frictionless and bonded frequencies: ``BladedDisk().modes()``).  The
default of ``casadi-hbm frf`` and ``verify``, the paper's studies and a study ``Case``."""


@dataclass(frozen=True)
class BladedDisk:
    """Table 1 parameters (SI units); every field can be overridden.  The field defaults are
    the package's one copy of Table 1 (and of N0 = 1100 N, A0 = 0, E0 = 5 N): the command line
    and :class:`~casadi_hbm.study.Case` take theirs from here (``BladedDisk.n0``, ...)."""

    n_sectors: int = 30
    """Number of blades/sectors Nb (>= 3)."""
    m_tip: float = 0.02
    m_middle: float = 0.1
    m_root: float = 0.055
    m_disk: float = 0.1
    k_tip: float = 5e5
    """Tip-middle spring, N/m."""
    k_middle: float = 2e6
    """Middle-root spring, N/m."""
    k_root: float = 1e8
    """Root-disk spring (the blade-root joint), N/m."""
    k_disk: float = 5e7
    """Disk_j-disk_{j+1} spring (cyclic), N/m."""
    k_ground: float = 1e7
    """Disk-ground spring, N/m."""
    c_tip: float = 0.4
    c_middle: float = 0.4
    c_root: float = 0.4
    c_disk: float = 0.4
    c_ground: float = 0.4
    kx: float = 2e8
    """Tangential stiffness of the Jenkins contact, N/m."""
    mu: float = 0.3
    """Friction coefficient."""
    n0: float = 1100.0
    """Static normal load N0, N."""
    a0: float = 0.0
    """Normal-load fluctuation amplitude A0, N."""
    e0: float = 5.0
    """Excitation amplitude E0 on the middle DOF, N."""
    engine_order: int = 1
    """Engine order EO of the travelling-wave excitation (nodal diameter EO)."""
    blade_stiffness_dev: tuple | None = None
    """Mistuning: Nb fractions delta_j > -1; blade j's k_tip, k_middle are scaled by 1 + delta_j
    (None: tuned)."""
    blade_mass_dev: tuple | None = None
    """Mistuning: Nb fractions > -1 scaling blade j's m_tip, m_middle, m_root (None: tuned)."""
    contact: str = "jenkins"
    """The root-joint contact: ``"jenkins"`` (the paper's: the relative motion r = x_root -
    x_disk slides against the prescribed normal load N0 + A0 cos) or ``"friction2d"`` (a 2D
    contact whose plane is inclined by :attr:`contact_angle` to r: tangential u = r cos(angle),
    normal approach v = r sin(angle), normal force max(N0 + A0 cos + kn v, 0); the static
    preload N0 is in equilibrium with the static load that creates it, a harmonic-0 force
    N0 sin(angle) on r, so the joint does not move at rest).  With angle 0 (or kn = 0 and
    angle 0) the 2D contact is the paper's."""
    kn: float = 0.0
    """Normal contact stiffness of the 2D contact, N/m (0: the normal load is the prescribed
    one alone)."""
    contact_angle: float = 0.0
    """Inclination of the 2D contact's plane to the relative motion, rad, in [0, pi/2)."""

    def __post_init__(self):
        check_int("n_sectors", self.n_sectors, lo=3, hi=100000)
        for name in ("blade_stiffness_dev", "blade_mass_dev"):
            object.__setattr__(self, name, _deviations(name, getattr(self, name),
                                                       self.n_sectors))
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.startswith("blade_"):
                continue
            if f.name.startswith("m_"):
                check_real(f.name, v, lo=0, lo_open=True)
            elif f.name.startswith(("k_", "c_")):
                check_real(f.name, v, lo=0)
            elif f.name in ("kx", "mu", "n0", "a0"):
                check_contact_param(f.name, v)      # the system's one rule (N0 > 0, ...)
            elif f.name == "e0":
                check_real(f.name, v)
        check_int("engine_order", self.engine_order, lo=0, hi=self.n_sectors - 1)
        if self.contact not in CONTACTS:
            raise ValueError(f"contact = {self.contact!r} is not allowed; allowed "
                             f"{list(CONTACTS)}")
        check_real("kn", self.kn, lo=0)
        check_real("contact_angle", self.contact_angle, lo=0, hi=math.pi / 2, hi_open=True,
                   hint="rad: the contact plane's inclination")

    @classmethod
    def mistuned(cls, level: float = 0.02, seed: int = 0, mass_level: float = 0.0,
                 **kw) -> "BladedDisk":
        """A disk with blade stiffness deviations drawn from N(0, level^2), independently per
        blade, by ``numpy.random.default_rng(seed)`` (the same seed gives the same disk); with
        ``mass_level`` > 0 the mass deviations are drawn next from N(0, mass_level^2).  Other
        fields as in the constructor.  ``level`` in [0, 0.2]: a draw of delta <= -1 (a spring
        of negative stiffness) is then practically impossible, and it is rejected anyway."""
        level = check_real("level", level, lo=0, hi=0.2)
        mass_level = check_real("mass_level", mass_level, lo=0, hi=0.2)
        seed = check_int("seed", seed, lo=0)
        nb = check_int("n_sectors", kw.get("n_sectors", cls.n_sectors), lo=3, hi=100000)
        rng = np.random.default_rng(seed)
        k_dev = tuple(float(v) for v in rng.normal(0.0, 1.0, nb) * level)
        m_dev = tuple(float(v) for v in rng.normal(0.0, 1.0, nb) * mass_level) \
            if mass_level > 0 else None
        return cls(blade_stiffness_dev=k_dev, blade_mass_dev=m_dev, **kw)

    @property
    def is_mistuned(self) -> bool:
        """True if any blade deviates (all-zero deviations are the tuned disk)."""
        return any(d is not None and any(v != 0.0 for v in d)
                   for d in (self.blade_stiffness_dev, self.blade_mass_dev))

    def with_(self, **kw) -> "BladedDisk":
        return replace(self, **kw)

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def params(self) -> dict:
        """Symbolic design parameters of the residual and their default values."""
        out = {"kx": self.kx, "mu": self.mu, "N0": self.n0, "A0": self.a0, "E0": self.e0}
        if self.contact == "friction2d":
            out["kn"] = self.kn
        return out

    def sector_phase(self, j: int) -> float:
        """Inter-blade phase 2 pi j EO / Nb of sector j."""
        return 2.0 * np.pi * j * self.engine_order / self.n_sectors

    def nodal_diameter(self, h: int) -> int:
        """Nodal diameter seen by harmonic h: h*EO mod Nb, folded to 0..Nb/2."""
        k = (h * self.engine_order) % self.n_sectors
        return min(k, self.n_sectors - k)

    def nt_multiple(self) -> int:
        """The AFT sample counts Nt for which the full and the cyclic model agree exactly are the
        multiples of this, Nb / gcd(EO, Nb) (30 for Table 1, 1 for EO = 0): sector j's contact
        signal is sector 0's shifted by j T EO / Nb, a whole number of samples only then (the
        full model samples each sector's contact on the same grid;
        ``casadi_hbm.harmonics.auto_nt(nh, disk.nt_multiple())``)."""
        return self.n_sectors // math.gcd(self.engine_order, self.n_sectors)

    # -- matrices ---------------------------------------------------------------------------
    def _sector_kc(self, j: int | None = None):
        """(K, C, M) of one sector without the disk-disk coupling; blade j's mistuning if
        j is given (j = None: the tuned sector)."""
        fk = 1.0 if j is None or self.blade_stiffness_dev is None else \
            1.0 + self.blade_stiffness_dev[j]
        fm = 1.0 if j is None or self.blade_mass_dev is None else 1.0 + self.blade_mass_dev[j]

        def chain(vals):
            A = np.zeros((4, 4))
            for (i, j), v in zip(((TIP, MIDDLE), (MIDDLE, ROOT), (ROOT, DISK)), vals):
                A[i, i] += v
                A[j, j] += v
                A[i, j] -= v
                A[j, i] -= v
            return A
        K = chain((fk * self.k_tip, fk * self.k_middle, self.k_root))      # 1.0 * k is exact
        M = np.diag([fm * self.m_tip, fm * self.m_middle, fm * self.m_root, self.m_disk])
        C = chain((self.c_tip, self.c_middle, self.c_root))
        K[DISK, DISK] += self.k_ground
        C[DISK, DISK] += self.c_ground
        return K, C, M

    def _coupling_factor(self, h: int) -> float:
        return 2.0 - 2.0 * np.cos(2.0 * np.pi * h * self.engine_order / self.n_sectors)

    def sector_matrices(self, nd: int, bonded: bool = False):
        """(K, C, M) of one sector for nodal diameter nd; ``bonded`` adds the stuck contact
        to the root joint (:attr:`joint_stiffness`)."""
        K, C, M = self._sector_kc()
        g = 2.0 - 2.0 * np.cos(2.0 * np.pi * nd / self.n_sectors)
        K[DISK, DISK] += g * self.k_disk
        C[DISK, DISK] += g * self.c_disk
        if bonded:
            b = np.zeros(4)
            b[ROOT], b[DISK] = 1.0, -1.0
            K = K + self.joint_stiffness * np.outer(b, b)
        return K, C, M

    @property
    def joint_stiffness(self) -> float:
        """The stuck contact's stiffness along the joint's relative motion: kx for the Jenkins
        contact, ``kx cos^2 + kn sin^2`` (angle: contact_angle) for the inclined 2D one."""
        if self.contact != "friction2d":
            return self.kx
        c, s_ = math.cos(self.contact_angle), math.sin(self.contact_angle)
        return self.kx * c * c + self.kn * s_ * s_

    # -- systems ----------------------------------------------------------------------------
    def system(self, model: str = "cyclic") -> MechanicalSystem:
        """The MechanicalSystem of the ``"full"`` disk (4*Nb DOFs) or of its ``"cyclic"``
        one-sector reduction (4 DOFs, harmonic h on nodal diameter h*EO)."""
        if model == "cyclic":
            if self.is_mistuned:
                raise ValueError("model = 'cyclic' needs a tuned disk: this one is mistuned "
                                 "(blade_stiffness_dev/blade_mass_dev); use model = 'full'")
            return self._cyclic_system()
        if model == "full":
            return self._full_system()
        raise ValueError(f"model = {model!r} is not allowed; allowed 'cyclic' or 'full'")

    def _contact(self, b, j):
        if self.contact == "friction2d":
            c, s_ = math.cos(self.contact_angle), math.sin(self.contact_angle)
            return Contact(b=np.vstack([c * b, s_ * b]), law="friction2d",
                           law_params={"kt": "kx", "mu": "mu", "kn": "kn", "n0": "N0",
                                       "a0": "A0", "phase": self.sector_phase(j), "g0": 0.0})
        return Contact(b=b, kx="kx", mu="mu", n0="N0", a0="A0", phase=self.sector_phase(j))

    def _preload_forcing(self, rows):
        """The load in equilibrium with the 2D contact's prescribed normal load: N0 sin(angle)
        (harmonic 0) and A0 sin(angle) cos(wt + phase_j) (harmonic 1) on each sector's relative
        coordinate ``rows[j]``, so that the prescribed load presses the contact without moving
        the structure (as the paper's N(t) does); none for the Jenkins contact or a zero
        angle."""
        s_ = math.sin(self.contact_angle)
        if self.contact != "friction2d" or s_ == 0.0:
            return []
        n = rows[0].size
        static, fc, fs = np.zeros(n), np.zeros(n), np.zeros(n)
        for j, b in enumerate(rows):
            ph = self.sector_phase(j)
            static += s_ * b
            fc += s_ * np.cos(ph) * b
            fs -= s_ * np.sin(ph) * b
        return [Forcing(harmonic=0, cos_amp=static, scale="N0"),
                Forcing(harmonic=1, cos_amp=fc, sin_amp=fs, scale="A0")]

    def _cyclic_system(self):
        K, C, M = self._sector_kc()
        e = np.zeros((4, 4))
        e[DISK, DISK] = 1.0
        b = np.zeros(4)
        b[ROOT], b[DISK] = 1.0, -1.0
        fc = np.zeros(4)
        fc[MIDDLE] = 1.0
        return MechanicalSystem(
            M=M, C=C, K=K, contacts=[self._contact(b, 0)],
            forcing=[Forcing(harmonic=1, cos_amp=fc, sin_amp=np.zeros(4), scale="E0")]
            + self._preload_forcing([b]),
            params=self.params,
            harmonic_terms=[(self.k_disk * e, self.c_disk * e, self._coupling_factor)],
            dof_groups={"tip": [TIP], "middle": [MIDDLE], "root": [ROOT], "disk": [DISK]},
            name="bladed_disk_cyclic")

    def _full_system(self):
        import scipy.sparse as sp
        nb = self.n_sectors
        blocks = [[sp.csr_matrix(a) for a in self._sector_kc(j)] for j in range(nb)]  # blade j's
        K, C = (sp.block_diag([b[i] for b in blocks], format="lil") for i in (0, 1))
        M = sp.block_diag([b[2] for b in blocks], format="csr")
        for j in range(nb):
            a, b_ = 4 * j + DISK, 4 * ((j + 1) % nb) + DISK
            for A, v in ((K, self.k_disk), (C, self.c_disk)):
                A[a, a] += v
                A[b_, b_] += v
                A[a, b_] -= v
                A[b_, a] -= v
        n = 4 * nb
        contacts = []
        fc, fs = np.zeros(n), np.zeros(n)
        rows = []
        for j in range(nb):
            b = np.zeros(n)
            b[4 * j + ROOT], b[4 * j + DISK] = 1.0, -1.0
            rows.append(b)
            contacts.append(self._contact(b, j))
            ph = self.sector_phase(j)
            fc[4 * j + MIDDLE] = np.cos(ph)     # E0 cos(wt + ph) = E0 (cos ph cos wt - sin ph sin wt)
            fs[4 * j + MIDDLE] = -np.sin(ph)
        groups = {name: [4 * j + d for j in range(nb)] for d, name in enumerate(DOF_NAMES)}
        return MechanicalSystem(M=M, C=C.tocsr(), K=K.tocsr(), contacts=contacts,
                                forcing=[Forcing(harmonic=1, cos_amp=fc, sin_amp=fs, scale="E0")]
                                + self._preload_forcing(rows),
                                params=self.params, dof_groups=groups, name="bladed_disk_full")

    def expand_cyclic(self, X_sector, nh) -> np.ndarray:
        """Full-model coefficients (DOF-major, 4*Nb DOFs) from the one-sector solution:
        sector j is sector 0 advanced by j*EO/Nb of a period (harmonic h rotated by h*psi_j).
        ``nh``: Nh (harmonics 0..Nh), or the harmonic set / :class:`HarmonicLayout` of
        ``X_sector`` (the full-model coefficients are then in the same set)."""
        from .harmonics import HarmonicLayout, harmonic_set
        hs = harmonic_set(nh)
        lay = HarmonicLayout(nt=2 * hs[-1] + 1, harmonics=hs)
        ncoef = lay.ncoef
        Xs = np.asarray(X_sector, dtype=float).reshape(4, ncoef)
        out = np.empty((self.n_sectors, 4, ncoef))
        for j in range(self.n_sectors):
            psi = self.sector_phase(j)
            for h, ic, is_ in zip(hs, lay.cos_index, lay.sin_index):
                if h == 0:
                    out[j, :, 0] = Xs[:, 0]
                    continue
                c, s = Xs[:, ic], Xs[:, is_]
                ch, sh = np.cos(h * psi), np.sin(h * psi)
                out[j, :, ic] = c * ch + s * sh
                out[j, :, is_] = s * ch - c * sh
        return out.reshape(-1)

    # -- linear modal analysis ----------------------------------------------------------------
    def modes(self, family: int = 0) -> dict:
        """Natural frequencies (Hz) per nodal diameter 0..Nb/2 of the given mode family
        (0 = first) for the frictionless (contact removed) and bonded (contact stuck:
        :attr:`joint_stiffness`) interface.
        Tuned disks only (a mistuned disk has no nodal diameters)."""
        check_int("family", family, lo=0, hi=3)
        if self.is_mistuned:
            raise ValueError("modes() needs a tuned disk: a mistuned disk has no nodal "
                             "diameters (blade_stiffness_dev/blade_mass_dev are set)")
        nds = list(range(self.n_sectors // 2 + 1))
        out = {"nd": nds, "frictionless_hz": [], "bonded_hz": []}
        for nd in nds:
            for key, bonded in (("frictionless_hz", False), ("bonded_hz", True)):
                K, _, M = self.sector_matrices(nd, bonded)
                lam = sla.eigh(K, M, eigvals_only=True)
                out[key].append(float(np.sqrt(lam[family]) / (2 * np.pi)))
        return out


def _deviations(name, value, nb):
    """None, or a tuple of Nb finite floats > -1 (a hashable field of the frozen dataclass)."""
    if value is None:
        return None
    try:
        vals = [v for v in value]
    except TypeError:
        raise ValueError(f"{name} must be None or a sequence of {nb} fractions (one per "
                         f"blade), got {value!r}") from None
    if len(vals) != nb:
        raise ValueError(f"{name} must have n_sectors = {nb} entries (one per blade), "
                         f"got {len(vals)}")
    return tuple(check_real(f"{name}[{j}]", v, lo=-1, lo_open=True) for j, v in enumerate(vals))
