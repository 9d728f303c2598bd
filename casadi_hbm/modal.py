"""The forced response synthesised from a nonlinear mode, and damper design on modal properties
(issue 16, items 3 and 4).

Single-nonlinear-mode synthesis (:func:`synthesize`; Krack, Computers & Structures 2015, and
Szemplinska-Stupnicka's single-mode method).  Near a well separated resonance the forced
response is taken as the nonlinear mode at the phase and amplitude that balance the excitation:
with the backbone's mode shape ``Psi(a)`` (harmonic 1 of the normalised coefficients
``u = X / sc(a)``, complex ``Psi = u_c - i u_s``), frequency ``omega(a)`` and damping ratio
``zeta(a) = xi / (2 omega)`` (the linear damping C included: the EPMC's ``xi M`` balances all of
the dissipation), the one-mode equation of the complex modal amplitude ``q = a e^{i phi}`` is

    m(a) (omega(a)^2 - Omega^2 + 2 i zeta(a) omega(a) Omega) q = f(a),
    m(a) = Psi^H M Psi,   f(a) = Psi^H F1,

``F1 = F1c - i F1s`` the harmonic-1 excitation of the forced residual (``residual.excitation``;
the same complex convention as ``x1 = c1 - i s1``, x(t) = Re(x1 e^{i Omega t})).  With
``norm="modal"`` the shape is mass-normalised at harmonic 1, so m = 1 (computed anyway); with a
DOF norm m is the modal mass of that normalisation.  Its modulus gives, with ``y = Omega^2``
and ``g = |f| / (m a)``,

    y^2 - 2 omega^2 (1 - 2 zeta^2) y + omega^4 - g^2 = 0,
    Omega^2 = omega^2 (1 - 2 zeta^2) +- sqrt(D),   D(a) = g^2 - 4 zeta^2 (1 - zeta^2) omega^4,

two branches (upper +, lower -, the lower only where its Omega^2 > 0) where D >= 0.  The
synthesised peak is the largest amplitude with a real Omega: the largest root of D along the
backbone (``Backbone.at``: omega, xi and the shape u by cubic Hermite interpolation in
ln a), then solved exactly on the EPMC equations with the peak condition, at ``Omega =
omega sqrt(1 - 2 zeta^2)``.
The physical response is the mode shifted in time by the phase, ``x1 -> x1 e^{i h phi}`` on
harmonic h (harmonic 0 unchanged), ``e^{i phi} = f / (m a (omega^2 - Omega^2 + i xi Omega))``;
a time shift leaves the largest displacement over a period unchanged, so the response measure
(``records.max_amplitude``: the tip amplitude of the bladed disk) along the curve is the
backbone point's.

What the approximation neglects: the other modes (their quasi-static and resonant
contributions, which the forced HBM response keeps: the error grows as the modes come closer
and as the damping grows), the part of the excitation that is not modal (only the projection
``Psi^H F1`` drives the mode; the remainder ``F1 - M Psi f / m`` is dropped), excitation at
harmonics other than 1, and the change of the mode shape by the forcing (the shape is the
autonomous one at the same amplitude, in particular its phase relation between DOFs: with a
strongly non-proportional friction damping the forced response's shape differs).  Exact for a
linear system forced on one mode of proportional damping (tested).

Damper design on modal properties (:func:`modal_optimal_load`): the value of one system
parameter (the normal load ``"N0"``) that maximises the modal damping ratio zeta at a given
amplitude a (``objective="damping"``), or minimises the synthesised peak for a given excitation
(``objective="peak"``), each one Ipopt NLP on the EPMC graph (``EPMCResidual.f_E``, built on
``residual.f_R``) with the smoothed contact law (eps > 0: Ipopt assumes C2 functions; the
exact law's derivatives jump, docs/design-notes.md).  Damping: unknowns (u, omega, xi, n),
``E(u, omega, xi, a, p(n)) = 0``, maximise ``xi / (2 omega)``.  Peak: unknowns
(u, omega, xi, ln a, n), ``E = 0`` and the peak condition ``|f| / (m a omega^2) =
2 zeta sqrt(1 - zeta^2)`` (D = 0), minimise a (or the harmonic-1 amplitude of one DOF,
``dof=``): the peak condition as a constraint rather than a bounded scalar search over the load
with a backbone and a synthesis per trial, because the NLP needs the backbone once (its start)
and then costs Newton-like iterations on one EPMC point with exact first derivatives, whereas a
scalar search needs ~10-20 backbones; the scalar search is what the tests use to check it (a
dense scan).  Ipopt tracks the root of D it starts on (the largest at the start load): the
answer is verified by a backbone and a synthesis at the optimum (``verify``).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.optimize import brentq

from ._validate import check_int, check_real
from .design import IPOPT_SUCCESS, ipopt_options, plain
from .nma import EPMCResidual, backbone
from .records import Measure, Record, default_records
from .solve import newton

OBJECTIVES = ("damping", "peak")
"""The objectives of :func:`modal_optimal_load`."""


# -- harmonic-1 helpers ---------------------------------------------------------------------------
def _h1(layout, ndof, X):
    """(c1, s1) per DOF of coefficients X (DOF-major)."""
    cols = layout.columns(1)
    Xr = np.asarray(X, dtype=float).reshape(ndof, layout.ncoef)
    return Xr[:, cols[0]], Xr[:, cols[1]]


def rotate(layout, ndof, X, phi) -> np.ndarray:
    """Coefficients X of x(t) shifted by the phase phi of harmonic 1: ``x1_h -> x1_h e^{i h
    phi}`` on each harmonic h (``x_h = c_h - i s_h``), the mean unchanged (a time shift by
    phi / Omega)."""
    Xr = np.array(X, dtype=float).reshape(ndof, layout.ncoef)
    out = Xr.copy()
    for h in layout.harmonics:
        if h == 0:
            continue
        ic, is_ = layout.columns(h)
        c, s = Xr[:, ic], Xr[:, is_]
        ch, sh = math.cos(h * phi), math.sin(h * phi)
        out[:, ic] = c * ch + s * sh
        out[:, is_] = s * ch - c * sh
    return out.ravel()


def modal_quantities(residual, X, a, F1):
    """(modal mass m = Psi^H M Psi, complex modal force f = Psi^H F1) of the shape of full
    coefficients X at amplitude a (Psi = harmonic 1 of X / a; F1 = F1c - i F1s)."""
    sysm = residual.system
    c, s = _h1(residual.layout, sysm.ndof, X)
    c, s = c / a, s / a
    M = sysm.M
    m = float(c @ (M @ c) + s @ (M @ s))
    psi = c - 1j * s
    return m, complex(np.conj(psi) @ F1)


def _excitation_h1(residual, p):
    """Complex harmonic-1 excitation F1c - i F1s per DOF of the forced residual at p, and the
    largest excitation coefficient of the other harmonics >= 1 (must be 0 here)."""
    Fe = np.asarray(residual.excitation(p), dtype=float)
    lay, n = residual.layout, residual.system.ndof
    if 1 not in lay.harmonics:
        raise ValueError("the residual has no harmonic 1: the synthesis needs it")
    Fr = Fe.reshape(n, lay.ncoef)
    c, s = _h1(lay, n, Fe)
    other = 0.0
    for h in lay.harmonics:
        if h >= 2:
            other = max(other, float(np.abs(Fr[:, lay.columns(h)]).max()))
    return c - 1j * s, other


def _excitation_params(residual):
    """Names of the parameters that scale an excitation of a harmonic >= 1."""
    lay, n = residual.layout, residual.system.ndof
    G = sp.csc_matrix(residual.fe_matrix)
    rows_h = np.tile(lay.harmonic_of_coef, n)
    names = residual.system.param_names
    out = set()
    for j, name in enumerate(names):
        col = G[:, 1 + j]
        if col.nnz and np.any(rows_h[col.indices] >= 1):
            out.add(name)
    return out


def _check_same_system(residual, p_backbone, p_forced):
    """p_forced equals the backbone's parameters except for the excitation scales."""
    names = residual.system.param_names
    exc = _excitation_params(residual)
    for name, v0, v1 in zip(names, p_backbone, p_forced):
        if name in exc:
            continue
        if not np.isclose(v0, v1, rtol=1e-12, atol=0.0):
            raise ValueError(f"p_forced[{name!r}] = {v1:g} differs from the backbone's "
                             f"{name} = {v0:g}; allowed: only the excitation scales "
                             f"({', '.join(sorted(exc)) or 'none'}) may differ")


def _bind_measure(residual, measure):
    if measure is None:
        return default_records(residual)[0]
    if isinstance(measure, Measure):
        return measure.bind(residual)
    if isinstance(measure, Record):
        return measure
    raise ValueError("measure must be None, a casadi_hbm.measure(...) or a Record")


# -- synthesis ------------------------------------------------------------------------------------
@dataclass
class SynthesisPeak:
    """The synthesised resonance peak (largest amplitude with a real Omega)."""

    found: bool
    """False if D >= 0 at the backbone's largest amplitude (the peak lies beyond it) or
    nowhere (the excitation does not reach the backbone's smallest amplitude)."""
    a: float
    """Modal amplitude at the peak, in the backbone's norm units."""
    freq_hz: float
    """Excitation frequency of the peak, Omega / 2 pi = omega sqrt(1 - 2 zeta^2) / 2 pi, Hz."""
    omega: float
    """Omega of the peak, rad/s."""
    mode_freq_hz: float
    """The backbone's frequency omega(a) / 2 pi there, Hz."""
    zeta: float
    """The modal damping ratio there."""
    value: float
    """The response measure there (e.g. the tip amplitude max_t |x_tip(t)|, m)."""
    X: np.ndarray = field(repr=False, default=None)
    """Full coefficients of the synthesised response at the peak (phase of the excitation)."""
    message: str = ""


@dataclass
class SynthesisResult:
    """The synthesised forced response: the curve (``Omega``, ``a``, ...) in order along the
    response (lower branch with increasing a, the peak, the upper branch with decreasing a) and
    its :class:`SynthesisPeak`."""

    omega: np.ndarray
    """Excitation frequency per curve point, rad/s."""
    freq_hz: np.ndarray
    a: np.ndarray
    """Modal amplitude per curve point (norm units)."""
    branch: np.ndarray
    """-1 lower branch (Omega < omega), +1 upper, 0 the peak."""
    phase: np.ndarray
    """Phase phi of harmonic 1 relative to the excitation's phase-normalised mode, rad."""
    values: np.ndarray
    """The response measure per curve point."""
    X: np.ndarray = field(repr=False)
    """(n, nx) synthesised full coefficients (shifted by the phase)."""
    peak: SynthesisPeak = None
    measure: str = ""
    modal_mass: np.ndarray = field(repr=False, default=None)
    """m(a) per backbone point."""
    modal_force: np.ndarray = field(repr=False, default=None)
    """|f(a)| per backbone point."""
    discriminant: np.ndarray = field(repr=False, default=None)
    """D(a) / omega^4 per backbone point (>= 0 where Omega is real)."""
    wall_s: float = float("nan")

    def as_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items()
             if k not in ("X", "peak", "modal_mass", "modal_force", "discriminant")}
        pk = {k: v for k, v in asdict(self.peak).items() if k != "X"}
        return plain(d | {"peak": pk})


def synthesize(backbone, residual, p_forced, measure=None, refine=True) -> SynthesisResult:
    """Single-nonlinear-mode synthesis of the forced response from ``backbone`` (a
    :class:`~casadi_hbm.nma.Backbone` of ``residual`` at the unforced parameters) for the
    forced parameters ``p_forced`` (the backbone's parameters with the excitation scales set,
    e.g. ``E0 = 5``; any other difference is refused), the formulation and what it neglects
    in the module docstring.  ``residual`` is the forced HBMResidual (its harmonic-1
    excitation drives the mode; an excitation of harmonics >= 2 is refused).  ``measure``: the
    response measure (default ``tip_amp_m``, the largest tip displacement over a period, or
    ``amp_m`` over every DOF; or any ``casadi_hbm.measure(...)``).  ``refine``: the peak's
    root of D, found on the interpolated backbone, is then solved exactly on the EPMC
    equations with the peak condition (:func:`peak_point`; Newton in (u, omega, xi, ln a)),
    so that it does not depend on the backbone's point spacing (``peak.message`` says
    "refined" or "interpolated").  Returns the curve and the peak
    (:class:`SynthesisResult`)."""
    t0 = time.perf_counter()
    lay, sysm = residual.layout, residual.system
    n = sysm.ndof
    Xb = np.asarray(backbone.X, dtype=float)
    if Xb.ndim != 2 or Xb.shape[1] != residual.nx:
        raise ValueError(f"the backbone's X has shape {Xb.shape}: not of this residual "
                         f"(nx = {residual.nx})")
    if Xb.shape[0] < 2:
        raise ValueError("the backbone needs at least 2 points")
    p_forced = np.asarray(p_forced, dtype=float)
    if p_forced.shape != (len(sysm.params),):
        raise ValueError(f"p_forced must have shape ({len(sysm.params)},), got "
                         f"{p_forced.shape}")
    _check_same_system(residual, np.asarray(backbone.p, dtype=float), p_forced)
    F1, other = _excitation_h1(residual, p_forced)
    if other > 0:
        raise ValueError("p_forced excites harmonics >= 2: the single-mode synthesis takes "
                         "a harmonic-1 excitation only")
    if not np.any(F1):
        raise ValueError("p_forced has no harmonic-1 excitation (e.g. E0 = 0): nothing "
                         "drives the mode")
    rec = _bind_measure(residual, measure)
    a_b = np.asarray(backbone.a, dtype=float)
    w_b, xi_b = np.asarray(backbone.omega, dtype=float), np.asarray(backbone.xi, dtype=float)
    mf = [modal_quantities(residual, X, a, F1) for X, a in zip(Xb, a_b)]
    m_b = np.array([v[0] for v in mf])
    f_b = np.array([v[1] for v in mf])

    def disc(a, w, xi, m, f):
        z = xi / (2 * w)
        g = abs(f) / (m * a * w ** 2)
        return g ** 2 - 4 * z ** 2 * (1 - z ** 2)

    D = np.array([disc(a, w, xi, m, f) for a, w, xi, m, f in zip(a_b, w_b, xi_b, m_b, f_b)])
    peak = _peak(backbone, residual, p_forced, rec, F1, D, disc, a_b, refine)
    rows = []                                  # (order key, Omega, a, branch, phase, X)
    for k in range(a_b.size):
        if D[k] < 0:
            continue
        a, w, xi, m, f = a_b[k], w_b[k], xi_b[k], m_b[k], f_b[k]
        z = xi / (2 * w)
        for sgn in (-1, 1):
            y = w ** 2 * (1 - 2 * z ** 2) + sgn * w ** 2 * math.sqrt(D[k])
            if y <= 0:
                continue
            if peak.found and a > peak.a:
                continue
            W = math.sqrt(y)
            phi = _phase(f, m, a, w, xi, W)
            rows.append((sgn, a, W, phi, k))
    lower = sorted([r for r in rows if r[0] < 0], key=lambda r: r[1])
    upper = sorted([r for r in rows if r[0] > 0], key=lambda r: -r[1])
    om, aa, br, ph, XX, vals = [], [], [], [], [], []
    seq = lower + ([None] if peak.found else []) + upper
    for r in seq:
        if r is None:
            om.append(peak.omega), aa.append(peak.a), br.append(0), XX.append(peak.X)
            ph.append(float("nan")), vals.append(peak.value)
            continue
        sgn, a, W, phi, k = r
        Xs = rotate(lay, n, Xb[k], phi)
        om.append(W), aa.append(a), br.append(sgn), ph.append(phi), XX.append(Xs)
        vals.append(float(rec(Xs, W, p_forced)))
    om = np.array(om)
    return SynthesisResult(
        omega=om, freq_hz=om / (2 * np.pi), a=np.array(aa), branch=np.array(br, dtype=int),
        phase=np.array(ph), values=np.array(vals),
        X=np.array(XX) if XX else np.zeros((0, residual.nx)), peak=peak, measure=rec.name,
        modal_mass=m_b, modal_force=np.abs(f_b), discriminant=D,
        wall_s=time.perf_counter() - t0)


def _phase(f, m, a, w, xi, W) -> float:
    """phi with e^{i phi} = f / (m a (w^2 - W^2 + i xi W))."""
    return float(np.angle(f / (m * a * complex(w ** 2 - W ** 2, xi * W))))


def _peak(backbone, residual, p_forced, rec, F1, D, disc, a_b, refine=True) -> SynthesisPeak:
    """The largest root of D along the backbone, interpolated in ln a (``Backbone.at``: cubic
    splines of omega, xi and the normalised shape u; not of X, which grows like a on the
    harmonics >= 1, so that the synthesis of a linear system stays exact)."""
    nan = float("nan")
    pos = np.flatnonzero(D >= 0)
    if pos.size == 0:
        return SynthesisPeak(False, nan, nan, nan, nan, nan, nan, None,
                             f"no real Omega on the backbone: the excitation is too weak to "
                             f"reach its smallest amplitude a = {a_b[0]:g}")
    k = int(pos[-1])
    if k == a_b.size - 1:
        return SynthesisPeak(False, nan, nan, nan, nan, nan, nan, None,
                             f"the peak lies beyond the backbone's largest amplitude a = "
                             f"{a_b[-1]:g} (extend amax)")

    def pt(s):
        a = math.exp(s)
        q = backbone.at(a)
        w, xi, X = float(q["omega"]), float(q["xi"]), np.asarray(q["X"], dtype=float)
        m, f = modal_quantities(residual, X, a, F1)
        return a, w, xi, X, m, f

    def fD(s):
        a, w, xi, X, m, f = pt(s)
        return disc(a, w, xi, m, f)

    s = brentq(fD, math.log(a_b[k]), math.log(a_b[k + 1]), xtol=1e-13, rtol=1e-14)
    a, w, xi, X, m, f = pt(s)
    message = "interpolated"
    if refine:
        ref = backbone.meta.get("ref_dof") if isinstance(backbone.meta, dict) else None
        epmc = EPMCResidual(residual, norm=backbone.norm, ref_dof=ref)
        if epmc.ref_dof is None:
            epmc.ref_dof = int(ref_from_shape(epmc, X))
        X0 = _phase_normalised(epmc, X, a)
        y0 = np.concatenate([epmc.u(X0, a), [w, xi]])
        z, r = peak_point(epmc, np.asarray(backbone.p, dtype=float), F1, y0, math.log(a))
        if r.success:
            a = math.exp(z[-1])
            w, xi = float(z[epmc.nx]), float(z[epmc.nx + 1])
            X = epmc.X(z[:epmc.nx], a)
            m, f = modal_quantities(residual, X, a, F1)
            message = "refined"
        else:
            message = f"interpolated (the refinement on the EPMC equations failed: {r.status})"
    z = xi / (2 * w)
    W = w * math.sqrt(max(1 - 2 * z ** 2, 0.0))
    Xs = rotate(residual.layout, residual.system.ndof, X, _phase(f, m, a, w, xi, W))
    return SynthesisPeak(True, a, W / (2 * np.pi), W, w / (2 * np.pi), z,
                         float(rec(Xs, W, p_forced)), Xs, message)


def ref_from_shape(epmc, X):
    """The DOF of the norm with the largest harmonic-1 amplitude of X (a phase reference)."""
    c, s = _h1(epmc.layout, epmc.system.ndof, X)
    d = epmc.norm_dofs
    return d[int(np.argmax(np.hypot(c[d], s[d])))]


def peak_condition(epmc, F1, y, lna):
    """``(P, dP/dy, dP/dln a)`` of the peak condition ``P = |f| / (m a omega^2) - 2 zeta
    sqrt(1 - zeta^2)`` (D = 0) at the EPMC unknowns ``y = (u, omega, xi)``."""
    nx = epmc.nx
    u, w, xi = y[:nx], float(y[nx]), float(y[nx + 1])
    a = math.exp(lna)
    uc, us = u[epmc.ic], u[epmc.is_]
    Fc, Fs = F1.real, -F1.imag
    M = sp.csr_matrix(epmc.system.M)
    fre, fim = uc @ Fc + us @ Fs, us @ Fc - uc @ Fs
    af = math.hypot(fre, fim)
    Muc, Mus = M @ uc, M @ us
    m = float(uc @ Muc + us @ Mus)
    g = af / (m * a * w ** 2)
    z = xi / (2 * w)
    sq = math.sqrt(1 - z * z)
    P = g - 2 * z * sq
    dh = 2 * sq - 2 * z * z / sq
    dy = np.zeros(nx + 2)
    dy[epmc.ic] = g * ((fre * Fc - fim * Fs) / af ** 2 - 2 * Muc / m)
    dy[epmc.is_] = g * ((fre * Fs + fim * Fc) / af ** 2 - 2 * Mus / m)
    dy[nx] = -2 * g / w + dh * z / w
    dy[nx + 1] = -dh / (2 * w)
    return P, dy, -g


def peak_point(epmc, p, F1, y0, lna0, tol=1e-12, max_iter=30):
    """The EPMC point where the peak condition holds: Newton on ``[E(y, a) = 0, P(y, a) = 0]``
    in ``(y, ln a)`` from ``(y0, lna0)``; returns (z = (y, ln a), NewtonResult)."""
    ny = epmc.ny

    def fj(zz):
        y, lna = zz[:ny], float(zz[ny])
        E, J, dE = epmc.evaluate(y, math.exp(lna), p)
        P, dPy, dPa = peak_condition(epmc, F1, y, lna)
        Jz = sp.bmat([[sp.csc_matrix(J), sp.csc_matrix(dE[:, None])],
                      [sp.csr_matrix(dPy[None, :]), sp.csr_matrix([[dPa]])]], format="csc")
        return np.concatenate([E, [P]]), Jz

    z0 = np.concatenate([y0, [lna0]])
    rs = _row_sizes(fj(z0)[1], z0, epmc.nx)
    r = newton(fj, z0, tol=tol, max_iter=max_iter,
               norm=lambda R: float(np.linalg.norm(R / rs)))
    return r.x, r


def _row_sizes(J, z, nx):
    """Per row, the size of its terms, sum_j |J_ij| zs_j with zs the unknowns' scales (the
    shape's largest entry for u, |omega|, |xi| and 1 for ln a): the residual rows of a
    Newton convergence test made of quantities of different units (forces, the amplitude and
    phase conditions, the peak condition)."""
    z = np.asarray(z, dtype=float)
    zs = np.abs(z).copy()
    zs[:nx] = max(np.abs(z[:nx]).max(), 1e-300)
    zs[nx + 2:] = 1.0
    rs = np.asarray(abs(sp.csr_matrix(J)) @ zs).ravel()
    return np.where(rs > 0, rs, 1.0)


# -- damper design on modal properties ------------------------------------------------------------
@dataclass
class ModalDesignResult:
    """Result of :func:`modal_optimal_load` (SI units; ``as_dict`` gives plain data)."""

    param: str
    objective: str
    """"damping" (maximise zeta at ``a``) or "peak" (minimise the synthesised peak)."""
    value: float
    """The optimal parameter value (e.g. N0*, N); NaN if no NLP was solved."""
    zeta: float
    """Modal damping ratio at the optimum (at ``a``)."""
    freq_hz: float
    """Nonlinear modal frequency omega(a) / 2 pi at the optimum, Hz."""
    a: float
    """The amplitude (norm units): the given one ("damping") or the synthesised peak's."""
    peak_freq_hz: float
    """"peak": the excitation frequency of the synthesised peak, Hz (NaN for "damping")."""
    peak_value: float
    """"peak": the response measure at the synthesised peak (NaN for "damping")."""
    ipopt_status: str
    ipopt_iterations: int
    success: bool
    """Ipopt succeeded and (``verify``) the backbone at the optimum agrees with the NLP."""
    message: str
    wall_s: float
    start_value: float = math.nan
    scan: list = field(default_factory=list)
    """Start scan: one dict per load (value, zeta or the peak's a, freq_hz, value)."""
    verified: dict = field(default_factory=dict)
    """The backbone (and synthesis) at the optimum: zeta, freq_hz, a, peak_freq_hz,
    peak_value, and with ``verify_residual`` the same with that (exact-law) residual."""
    timings: dict = field(default_factory=dict)
    """scan_s (start backbones), build_s (the NLP), solve_s (Ipopt), verify_s."""
    settings: dict = field(default_factory=dict)
    X: np.ndarray = field(repr=False, default=None)
    """Full coefficients of the EPMC point at the optimum."""

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("X")
        return plain(d)


def _phase_normalised(epmc, X, a):
    """X rotated so that the sine of harmonic 1 at epmc.ref_dof vanishes (the EPMC's phase
    condition), cosine positive."""
    lay, n = epmc.layout, epmc.system.ndof
    c, s = _h1(lay, n, X)
    r = int(epmc.ref_dof)
    return rotate(lay, n, X, math.atan2(s[r], c[r]))


def _point_from_backbone(epmc, bb, a, p):
    """(y, newton result) of the EPMC point at amplitude a, started from the backbone's
    interpolant there."""
    q = bb.at(a)
    w, xi, X = float(q["omega"]), float(q["xi"]), np.asarray(q["X"], dtype=float)
    X = _phase_normalised(epmc, X, a)
    y0 = np.concatenate([epmc.u(X, a), [w, xi]])
    rs = _row_sizes(epmc.evaluate(y0, a, p)[1], y0, epmc.nx)

    def fj(y):
        E, J, _ = epmc.evaluate(y, a, p)
        return E, J

    r = newton(fj, y0, tol=1e-12, max_iter=30, norm=lambda E: float(np.linalg.norm(E / rs)))
    return r.x, r


def _with(p, index, v):
    q = np.array(p, dtype=float)
    q[index] = v
    return q


class _ModalNLP:
    """The Ipopt NLP of :func:`modal_optimal_load` on ``epmc.f_E``: unknowns scaled by the start
    point, EPMC rows scaled by the start Jacobian's row maxima (see module docstring)."""

    def __init__(self, epmc, p, index, bounds, scale, objective, y0, a0, p_forced=None,
                 dof=None, ipopt=None, hessian="exact"):
        lay, n = epmc.layout, epmc.system.ndof
        nx, ny = epmc.nx, epmc.ny
        self.epmc, self.index, self.scale, self.objective = epmc, index, scale, objective
        self.ny = ny
        u0 = y0[:nx].reshape(n, lay.ncoef)
        du = np.abs(u0).max(axis=1)
        du = np.repeat(np.maximum(du, 1e-6 * du.max()), lay.ncoef)
        self.dy = np.concatenate([du, [abs(y0[nx]), max(abs(y0[nx + 1]), 1e-12)]])
        p_here = _with(p, index, p[index])
        J = epmc.evaluate(y0, a0, p_here)[1]
        Js = (sp.csc_matrix(J) @ sp.diags(self.dy)).tocsr()
        rs = np.asarray(abs(Js).max(axis=1).todense()).ravel()
        self.rs = np.where(rs > 0, rs, 1.0)
        nn = ca.MX.sym("n")
        Y = ca.MX.sym("y", ny)
        y = ca.DM(self.dy) * Y
        sel = np.zeros(len(p))
        sel[index] = 1.0
        P = ca.DM(_with(p, index, 0.0)) + scale * nn * ca.DM(sel)
        u, w, xi = y[:nx], y[nx], y[nx + 1]
        zeta0 = y0[nx + 1] / (2 * y0[nx])
        self.zeta0 = zeta0
        if objective == "damping":
            a = ca.DM(a0)
            x = ca.vertcat(nn, Y)
            E = epmc.f_E(u, w, xi, a, P) / ca.DM(self.rs)
            f = -(xi / (2 * w)) / zeta0
            g = E
        else:
            s = ca.MX.sym("s")                       # ln a, scaled: a = a0 exp(s)
            a = a0 * ca.exp(s)
            x = ca.vertcat(nn, Y, s)
            E = epmc.f_E(u, w, xi, a, P) / ca.DM(self.rs)
            ur = ca.reshape(u, lay.ncoef, n).T             # (ndof, ncoef), DOF-major rows
            ic, is_ = lay.columns(1)
            uc, us = ur[:, ic], ur[:, is_]
            Pf = ca.DM(_with(p_forced, index, 0.0)) + scale * nn * ca.DM(sel)
            Fe = ca.reshape(epmc.residual.f_Fe(Pf), lay.ncoef, n).T
            Fc, Fs = Fe[:, ic], Fe[:, is_]
            fre = ca.dot(uc, Fc) + ca.dot(us, Fs)
            fim = ca.dot(us, Fc) - ca.dot(uc, Fs)
            M = ca.DM(sp.csc_matrix(epmc.system.M).toarray())
            m = ca.dot(uc, ca.mtimes(M, uc)) + ca.dot(us, ca.mtimes(M, us))
            z = xi / (2 * w)
            cond = (ca.sqrt(fre ** 2 + fim ** 2) / (m * a * w ** 2)
                    - 2 * z * ca.sqrt(1 - z ** 2)) / (2 * zeta0)
            g = ca.vertcat(E, cond)
            if dof is None:
                obj = a
                self.obj0 = a0
            else:
                obj = a * ca.sqrt(uc[dof] ** 2 + us[dof] ** 2)
                self.obj0 = a0 * float(np.hypot(u0[dof, ic], u0[dof, is_]))
            f = obj / self.obj0
        self.x = x
        self.nx_nlp = int(x.numel())
        self.lbx = np.full(self.nx_nlp, -np.inf)
        self.ubx = np.full(self.nx_nlp, np.inf)
        self.lbx[0], self.ubx[0] = bounds[0] / scale, bounds[1] / scale
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-10, "ipopt.max_iter": 300,
                "ipopt.hessian_approximation": hessian} | ipopt_options(ipopt or {})
        self.solver = ca.nlpsol("modal_design", "ipopt", {"x": x, "f": f, "g": g}, opts)
        self.ng = int(g.numel())

    def solve(self, value, y0):
        x0 = np.concatenate([[value / self.scale], y0 / self.dy]
                            + ([[0.0]] if self.objective == "peak" else []))
        sol = self.solver(x0=np.clip(x0, self.lbx, self.ubx), lbx=self.lbx, ubx=self.ubx,
                          lbg=np.zeros(self.ng), ubg=np.zeros(self.ng))
        st = self.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        value = float(x[0] * self.scale)
        y = x[1:1 + self.ny] * self.dy
        ls = float(x[-1]) if self.objective == "peak" else 0.0
        return (value, y, ls, st.get("return_status", "unknown"),
                int(st.get("iter_count", -1)), bool(st.get("success", False)))


def _scale_of(bounds):
    return 10.0 ** math.floor(math.log10(max(abs(bounds[0]), abs(bounds[1]))))


def modal_optimal_load(residual, p, param="N0", bounds=(600.0, 3000.0), *, objective="damping",
                       amplitude=None, p_forced=None, amin=None, amax=None, norm="modal",
                       mode=0, near_hz=None, n_scan=5, start=None, dof=None, measure=None,
                       ipopt=None, hessian="limited-memory", verify=True, verify_residual=None,
                       options=None, progress=None) -> ModalDesignResult:
    """The value of the parameter ``param`` (default the normal load ``"N0"``) in ``bounds``
    that maximises the modal damping ratio at the amplitude ``amplitude`` (``objective=
    "damping"``) or minimises the synthesised peak for the excitation of ``p_forced``
    (``objective="peak"``): one Ipopt NLP on the EPMC graph (module docstring).

    ``residual``: the forced :class:`~casadi_hbm.HBMResidual` with the smoothed law (eps > 0);
    ``p``: the unforced parameters (excitation zeroed, as for :func:`casadi_hbm.backbone`).
    The start: a backbone (``amin`` .. ``amplitude`` for "damping", ``amin`` .. ``amax`` for
    "peak"; ``norm``, ``mode``, ``near_hz``, ``options`` passed on) at each of ``n_scan``
    loads evenly spaced in ``bounds`` (or at ``start`` only), the best of them.  "peak":
    minimise the peak amplitude a (norm units; with ``norm="tip"`` the tip's harmonic-1
    amplitude) or, with ``dof``, the harmonic-1 amplitude of that DOF; ``measure`` is the
    response measure reported at the peak (as :func:`synthesize`).  ``hessian``:
    "limited-memory" (default, L-BFGS: first derivatives of the EPMC graph only; on the
    Table 1 disk at Nh = 7 12-40 Ipopt iterations) or "exact" (second derivatives of the
    smoothed law through ``residual.f_R``: a larger NLP to build, and on the disk more
    iterations, 100-220, at Nt = 256).  ``verify``: a backbone (and synthesis) at the optimum,
    ``verified``; ``verify_residual``: the same with another residual (the exact law).
    ``progress``: None or a callable taking a one-line message per stage.  Failures are
    reported (``success`` False, ``message``), not raised.

    The answer is a local optimum.  The damping ratio at a fixed amplitude is flat at its
    maximum (on the Table 1 disk at Nh = 7, 0.1 % over 80 N), and the AFT's time sampling puts
    ripples of ~1e-4 relative on it: at Nt = 240 it has two local maxima ~30 N apart (1105 and
    1134 N, L-BFGS found the first, the exact Hessian the second), at Nt = 960 one (1120 N).
    Take Nt large enough that the quantity optimised is smooth on the scale of its top.
    """
    t_all = time.perf_counter()
    say = progress or (lambda msg: None)
    if objective not in OBJECTIVES:
        raise ValueError(f"objective = {objective!r} is not allowed; allowed {list(OBJECTIVES)}")
    sysm = residual.system
    if param not in sysm.param_names:
        raise ValueError(f"param = {param!r} is not a parameter of the system; allowed "
                         f"{list(sysm.param_names)}")
    if getattr(residual, "eps", None) is None:
        raise ValueError("residual.eps = None: the NLP needs the smoothed law, a residual "
                         "built with eps > 0 (HBMResidual(..., eps=1e-3))")
    if len(bounds) != 2:
        raise ValueError("bounds must be (lo, hi)")
    lo = check_real("bounds[0]", bounds[0])
    hi = check_real("bounds[1]", bounds[1], lo=lo, lo_open=True,
                    hint="need bounds[0] < bounds[1]")
    n_scan = check_int("n_scan", n_scan, lo=1, hi=100)
    if start is not None:
        start = check_real("start", start, lo=lo, hi=hi)
    if hessian not in ("exact", "limited-memory"):
        raise ValueError(f"hessian = {hessian!r} is not allowed; allowed 'exact' or "
                         "'limited-memory'")
    index = sysm.param_names.index(param)
    p = np.asarray(p, dtype=float)
    if objective == "damping":
        if amplitude is None:
            raise ValueError("amplitude is required for objective = 'damping'")
        amplitude = check_real("amplitude", amplitude, lo=0, lo_open=True)
        if amin is None:
            amin = 1e-3 * amplitude
        amin = check_real("amin", amin, lo=0, lo_open=True, hi=amplitude, hi_open=True,
                          hint="need 0 < amin < amplitude")
        top = amplitude
    else:
        if p_forced is None:
            raise ValueError("p_forced is required for objective = 'peak'")
        if amin is None or amax is None:
            raise ValueError("amin and amax (the backbone's range) are required for "
                             "objective = 'peak'")
        amin = check_real("amin", amin, lo=0, lo_open=True)
        amax = check_real("amax", amax, lo=amin, lo_open=True, hint="need 0 < amin < amax")
        p_forced = np.asarray(p_forced, dtype=float)
        _check_same_system(residual, p, _with(p_forced, index, p[index]))
        top = amax
    if dof is not None:
        dof = check_int("dof", dof, lo=0, hi=sysm.ndof - 1)
    rec = _bind_measure(residual, measure)
    scale = _scale_of((lo, hi))
    bb_kw = {"mode": mode, "near_hz": near_hz, "options": options}
    settings = {"param": param, "bounds": [lo, hi], "objective": objective,
                "amplitude": amplitude, "amin": amin, "amax": amax, "norm": norm,
                "n_scan": n_scan, "hessian": hessian, "eps": residual.eps,
                "nh": residual.layout.nh, "nt": residual.layout.nt,
                "p": sysm.param_dict(p)}
    timings = {"scan_s": 0.0, "build_s": 0.0, "solve_s": 0.0, "verify_s": 0.0}
    epmc = EPMCResidual(residual, norm=norm)

    def evaluate_at(v, res=residual, ep=epmc):
        """(quantity to minimise, row, start (y, a)) at parameter value v by a backbone."""
        pv = _with(p, index, v)
        bb = backbone(ep, pv, amin, top, records=[rec], **bb_kw)
        if objective == "damping":
            if not (bb.success and bb.a[-1] >= amplitude * (1 - 1e-9)):
                return math.inf, {"value": v, "status": bb.status, "message": bb.message}, None
            y, r = _point_from_backbone(ep, bb, amplitude, pv)
            if not r.success:
                return math.inf, {"value": v, "status": "newton " + r.status}, None
            w, xi = y[-2], y[-1]
            row = {"value": v, "zeta": xi / (2 * w), "freq_hz": w / (2 * np.pi),
                   "status": bb.status}
            return -row["zeta"], row, (y, amplitude)
        if len(bb.a) < 2:          # no curve to synthesise from: reported, not raised
            return math.inf, {"value": v, "status": bb.status, "message": bb.message,
                              "found": False}, None
        pf = _with(p_forced, index, v)
        syn = synthesize(bb, res, pf, measure=rec)
        pk = syn.peak
        row = {"value": v, "a": pk.a, "peak_freq_hz": pk.freq_hz, "zeta": pk.zeta,
               "peak_value": pk.value, "status": bb.status, "found": pk.found,
               "message": pk.message}
        if not pk.found:
            return math.inf, row, None
        y, r = _point_from_backbone(ep, bb, pk.a, pv)
        if not r.success:
            return math.inf, row | {"status": "newton " + r.status}, None
        obj = pk.a if dof is None else pk.a * float(np.hypot(*[
            c[dof] for c in _h1(res.layout, sysm.ndof, y[:res.nx])]))
        return obj, row, (y, pk.a)

    t0 = time.perf_counter()
    loads = [start] if start is not None else list(np.linspace(lo, hi, n_scan))
    scan, best = [], None
    for v in loads:
        say(f"start: backbone at {param} = {v:g}")
        q, row, st = evaluate_at(float(v))
        scan.append(row)
        if st is not None and (best is None or q < best[0]):
            best = (q, float(v), st)
    timings["scan_s"] = time.perf_counter() - t0
    nan = math.nan

    def result(status, message, value=nan, y=None, a=nan, it=0, ok=False, verified=None):
        w = y[-2] if y is not None else nan
        xi = y[-1] if y is not None else nan
        X = epmc.X(y[:epmc.nx], a) if y is not None else None
        pkf = pkv = nan
        if objective == "peak" and y is not None:
            z = xi / (2 * w)
            pkf = w * math.sqrt(max(1 - 2 * z * z, 0.0)) / (2 * np.pi)
            pkv = float(rec(X, 2 * np.pi * pkf, _with(p_forced, index, value)))
        return ModalDesignResult(
            param=param, objective=objective, value=value,
            zeta=xi / (2 * w) if y is not None else nan,
            freq_hz=w / (2 * np.pi) if y is not None else nan, a=a, peak_freq_hz=pkf,
            peak_value=pkv, ipopt_status=status, ipopt_iterations=it, success=ok,
            message=message, wall_s=time.perf_counter() - t_all,
            start_value=best[1] if best else nan, scan=scan, verified=verified or {},
            timings=timings, settings=settings, X=X)

    if best is None:
        return result("no_start", "no start load gave a point: " + "; ".join(
            f"{param} = {r['value']:g}: {r.get('message') or r['status']}" for r in scan))
    _, v0, (y0, a0) = best
    say(f"Ipopt from {param} = {v0:g}")
    t0 = time.perf_counter()
    nlp = _ModalNLP(epmc, _with(p, index, v0), index, (lo, hi), scale, objective, y0, a0,
                    p_forced=p_forced, dof=dof, ipopt=ipopt, hessian=hessian)
    timings["build_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    value, y, ls, status, it, ok = nlp.solve(v0, y0)
    timings["solve_s"] = time.perf_counter() - t0
    a_opt = amplitude if objective == "damping" else a0 * math.exp(ls)
    ok = ok and status in IPOPT_SUCCESS
    if not ok:
        return result(status, f"Ipopt: {status}", value, y, a_opt, it, False)
    verified = {}
    message = ""
    if verify or verify_residual is not None:
        t0 = time.perf_counter()
        checks = ([("", residual, epmc)] if verify else []) + (
            [("exact_", verify_residual, EPMCResidual(verify_residual, norm=norm))]
            if verify_residual is not None else [])
        for tag, res_v, ep_v in checks:
            q, row, st = evaluate_at(value, res_v, ep_v)
            verified |= {tag + k: v for k, v in row.items() if k != "value"}
        timings["verify_s"] = time.perf_counter() - t0
        if verify:
            if objective == "damping":
                dz = abs(verified.get("zeta", nan) - y[-1] / (2 * y[-2]))
                good = dz <= 1e-6 * abs(verified.get("zeta", nan))
            else:
                good = bool(verified.get("found")) and abs(
                    verified["a"] - a_opt) <= 1e-4 * a_opt
            if not good:
                ok = False
                message = "; the backbone at the optimum does not confirm the NLP's point"
    z = y[-1] / (2 * y[-2])
    head = (f"{param}* = {value:.6g}: zeta = {z:.6g} at a = {a_opt:.6g}" if objective ==
            "damping" else f"{param}* = {value:.6g}: synthesised peak a = {a_opt:.6g}")
    return result(status, f"{head}; Ipopt {status} in {it} iterations" + message, value, y,
                  a_opt, it, ok, verified)
