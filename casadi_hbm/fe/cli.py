"""``casadi-hbm fe-frf MODEL``: the friction forced response of a tuned FE bladed-disk sector from
its matrix files, without Python (docs/fe.md).

The pipeline, one timed stage each: read the model (:func:`casadi_hbm.fe.io.load_fe_model`, or
the shipped generator ``blade[:key=value,...]``, :func:`casadi_hbm.fe.blade.blade_sector`); the
nodal-diameter matrices of every harmonic's ND ``h EO mod Nb`` (Craig-Bampton reduced onto the
contact, force and response DOFs with ``--n-modes`` fixed-interface modes, or kept whole); the
HBM residual; the frequency response by continuation; its peak.  Exit status: 0 the whole range
traced, 1 not (what was traced is printed and written, labelled incomplete), 2 a bad flag or a
bad model (one line naming it), 130 Ctrl-C/SIGTERM.
"""
from __future__ import annotations

import argparse
import inspect
import math
import os
import sys
import time

from .._io import to_json
from .._validate import check_int, check_real
from ..cli import (Interrupted, UserError, _add_json, _nt_arg, _output_file, _stage, _sub,
                   _write_frf_files,
                   _SWITCH, _user_path, plot_formats)
from ..harmonics import NH_MAX, NT_MAX

LAW_CHOICES = ("auto", "friction3d", "friction2d", "jenkins")
"""--law: ``auto`` is friction3d when the contact nodes carry x, y, z and jenkins when they carry
one DOF each (a lumped model in cylindrical frames)."""
N_MODES_AUTO = 20
"""Craig-Bampton modes per nodal diameter of ``--n-modes auto`` when the sector has more
interior DOFs than that (otherwise ``auto`` keeps every DOF: the reduction would not be
smaller)."""
UNREDUCED_MAX = 3000
"""Most independent DOFs of a sector run unreduced (``--n-modes none``): its ND matrices are
held dense, three complex n x n arrays per nodal diameter."""
WINDOW = (0.9, 1.03)
"""Default --fmin/--fmax as fractions of the first bonded mode of ND EO that the excitation
forces: the resonance softens from the bonded frequency as the contact slips."""
FORCED_REL = 1e-6
"""A mode counts as forced when its modal force |phi^H f| exceeds this fraction of the largest."""
EDGE_REL = 1e-9
"""A peak within this fraction of --fmin or --fmax is at the end of the range (a warning)."""
BLADE = "blade"
"""MODEL of the shipped generator: ``blade`` or ``blade:key=value,...``."""


def _pair(flag, text, n, kind=float, names=None):
    """A comma-separated tuple of ``n`` values of ``kind`` (one line naming the flag)."""
    parts = [s.strip() for s in str(text).split(",")]
    want = names or f"{n} comma-separated values"
    if len(parts) != n or not all(parts):
        raise UserError(f"{flag} = {text!r} must be {want}")
    try:
        return tuple(kind(s) for s in parts)
    except ValueError:
        raise UserError(f"{flag} = {text!r} must be {want} (numbers)") from None


def _n_modes_arg(text):
    t = text.strip().lower()
    if t in ("none", "auto"):
        return t
    try:
        return int(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither an integer >= 0 nor 'none' or "
                                         "'auto'") from None


# -- the model ---------------------------------------------------------------------------------
def _blade_value(key, text, default):
    t = text.strip()
    if t.lower() == "none":
        return None
    if isinstance(default, bool):
        if t.lower() in ("true", "false"):
            return t.lower() == "true"
        raise ValueError(f"{key} must be true or false, got {text!r}")
    if isinstance(default, str):
        return t
    try:
        return int(t) if isinstance(default, int) or (default is None and t.isdigit()) \
            else float(t)
    except ValueError:
        raise ValueError(f"{key} must be a number, got {text!r}") from None


def _generate_blade(spec):
    """``blade`` or ``blade:key=value,...`` -> FEModel (blade_sector's keyword arguments)."""
    try:
        from .blade import blade_sector
    except ImportError as e:
        if getattr(e, "name", "") == "casadi_hbm.fe.blade":
            raise UserError(f"MODEL {spec}: the blade generator (casadi_hbm.fe.blade) is not in "
                            "this version; give a model file") from None
        raise
    sig = inspect.signature(blade_sector)
    allowed = [k for k in sig.parameters if k != "name"]
    kw = {}
    rest = spec[len(BLADE) + 1:] if spec.startswith(BLADE + ":") else ""
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or key not in allowed:
            raise UserError(f"MODEL {spec}: {item!r} is not key=value with a key among "
                            f"{allowed}")
        try:
            kw[key] = _blade_value(key, val, sig.parameters[key].default)
        except ValueError as e:
            raise UserError(f"MODEL {spec}: {e}") from None
    try:
        return blade_sector(**kw), {"generator": "blade_sector", **kw}
    except ImportError as e:
        raise UserError(f"MODEL {spec}: {e}") from None
    except (ValueError, TypeError) as e:
        raise UserError(f"MODEL {spec}: {e}") from None


def read_model(args):
    """The FEModel of MODEL (a file, or the blade generator) and a label for the output."""
    spec = args.model
    if spec == BLADE or spec.startswith(BLADE + ":"):
        for flag, v in (("--format", args.format), ("--sidecar", args.sidecar),
                        ("--units", args.units)):
            if v is not None:
                raise UserError(f"{flag} applies to a model file, not to the generator {spec}")
        fe, _ = _generate_blade(spec)
        return fe
    from .io import FORMATS, load_fe_model
    if args.format is not None and args.format not in FORMATS:   # argparse checks; API use
        raise UserError(f"--format {args.format}: allowed {', '.join(FORMATS)}")
    sidecar = args.sidecar
    if sidecar is not None and sidecar.strip().lower() == "none":
        sidecar = False
    elif sidecar is not None and not os.path.isfile(sidecar):
        raise UserError(f"--sidecar {sidecar}: no such file (give a .json or .toml file, or "
                        "none)")
    try:
        return load_fe_model(spec, format=args.format, sidecar=sidecar, units=args.units)
    except ImportError as e:
        raise UserError(f"MODEL {spec}: {e}") from None
    except (ValueError, OSError) as e:
        msg = str(e)
        raise UserError(msg if spec in msg else f"MODEL {spec}: {msg}") from None
    except Exception as e:                  # a reader's own error on a file it cannot parse
        raise UserError(f"MODEL {spec}: cannot read it as {args.format or 'its extension says'}"
                        f" ({type(e).__name__}: {e})") from None


def _check_sets(fe, args):
    """Every node set the command uses exists (named by its flag), and the cyclic faces."""
    have = sorted(fe.node_sets)
    need = [("--contact-sets", args.contact_sets[0]), ("--contact-sets", args.contact_sets[1]),
            ("--force-set", args.force_set), ("--response-set", args.response_set)]
    for flag, name in need:
        if name not in fe.node_sets or len(fe.node_sets[name]) == 0:
            raise UserError(f"{flag} {name}: the model {args.model} has no (non-empty) node set "
                            f"{name!r}; its node sets: {', '.join(have) or 'none'}")
    for name in ("left", "right"):
        if name not in fe.node_sets:
            raise UserError(f"MODEL {args.model}: no node set {name!r} (the cyclic cut faces "
                            "'left' and 'right' are needed, e.g. in the sidecar); its node sets: "
                            f"{', '.join(have) or 'none'}")
    if fe.meta.get("n_sectors") is None:
        raise UserError(f"MODEL {args.model}: the number of sectors is not known (give "
                        "n_sectors in the sidecar)")


def _law(fe, args):
    """--law auto: jenkins for one DOF per contact node, else friction3d."""
    nodes = set(int(n) for n in fe.node_set(args.contact_sets[0]))
    count = {}
    for node, _ in fe.dofs:
        if int(node) in nodes:
            count[int(node)] = count.get(int(node), 0) + 1
    scalar = bool(count) and all(v == 1 for v in count.values())
    if args.law == "auto":
        return "jenkins" if scalar else "friction3d"
    if scalar and args.law != "jenkins":
        raise UserError(f"--law {args.law} needs x, y, z DOFs at the contact nodes; those of "
                        f"{args.model} carry one DOF each: allowed jenkins (or auto)")
    return args.law


def _n_modes(args, n_ind, n_kept):
    """--n-modes as FESector's n_modes (None: unreduced)."""
    interior = n_ind - n_kept
    v = args.n_modes
    if v == "auto":
        v = N_MODES_AUTO if interior > N_MODES_AUTO else "none"
    if v == "none":
        if n_ind > UNREDUCED_MAX:
            raise UserError(f"--n-modes none keeps all {n_ind} independent DOFs of the sector "
                            f"dense; allowed up to {UNREDUCED_MAX}: give a number of "
                            "Craig-Bampton modes (e.g. --n-modes 20)")
        return None
    check_int("--n-modes", v, lo=0, hi=max(interior, 0),
              hint=f"the sector has {interior} interior DOFs; none: unreduced")
    import importlib.util
    if importlib.util.find_spec("casadi_hbm.fe.reduction") is None:
        raise UserError("--n-modes: the Craig-Bampton reduction (casadi_hbm.fe.reduction) is "
                        "not in this version; use --n-modes none (small models)")
    return v


def _check_args(args):
    """The flags that need no model, by the library's rules, named by the flag."""
    args.contact_sets = _pair("--contact-sets", args.contact_sets, 2, str,
                              "BLADE,DISK: two node-set names")
    if args.force_dir is not None:
        v = _pair("--force-dir", args.force_dir, 3, float, "X,Y,Z: three numbers")
        if not all(map(math.isfinite, v)) or not any(v):
            raise UserError(f"--force-dir = {args.force_dir!r} must be a finite, non-zero "
                            "3-vector X,Y,Z")
        args.force_dir = v
    if args.damping is not None:
        al, be = _pair("--damping", args.damping, 2, float, "ALPHA,BETA: two numbers")
        check_real("--damping alpha", al, lo=0, hint="1/s, C = alpha M + beta K")
        check_real("--damping beta", be, lo=0, hint="s, C = alpha M + beta K")
        args.damping = (al, be)
    for flag, v, lo_open in (("--kt", args.kt, True), ("--kn", args.kn, False),
                             ("--mu", args.mu, True), ("--n0", args.n0, True),
                             ("--a0", args.a0, False), ("--e0", args.e0, True)):
        if v is not None:
            check_real(flag, v, lo=0, lo_open=lo_open)
    for flag, v in (("--fmin", args.fmin), ("--fmax", args.fmax)):
        if v is not None:
            check_real(flag, v, lo=0, lo_open=True, hint="Hz")
    if args.fmin is not None and args.fmax is not None and not args.fmin < args.fmax:
        raise UserError(f"--fmin = {args.fmin:g} must be below --fmax = {args.fmax:g}")
    if args.eo is not None:
        check_int("--eo", args.eo, lo=0)
    check_int("--nh", args.nh, lo=1, hi=NH_MAX)
    if args.nt is not None:
        from ..harmonics import check_nh_nt
        check_nh_nt(args.nh, args.nt, "--nh", "--nt")
    check_int("--max-points", args.max_points, lo=2)
    _output_file("--csv", args.csv)
    _output_file("--save", args.save)
    if args.plot is not None:
        _output_file("--plot", args.plot, plot_formats())


def _window(sysm, p, fs):
    """The default frequency window: WINDOW around the first bonded mode of ND EO (harmonic 1)
    whose modal force is not zero; (f_lo, f_hi, f_mode)."""
    import numpy as np

    from ..continuation import linear_modes
    f, V = linear_modes(sysm, p, h=1, bonded=True, near_hz=1.0, k=min(12, sysm.ndof - 2))
    fvec = sysm.forcing[0].cos_amp
    q = np.abs(V.conj().T @ fvec)
    ok = (q > FORCED_REL * q.max()) & (f > 0)
    if not ok.any():
        raise UserError(f"--force-set {fs.force_nodes.tolist()}: the excitation forces no mode "
                        "of harmonic 1; give --fmin and --fmax")
    f0 = float(f[np.flatnonzero(ok)[0]])
    return WINDOW[0] * f0, WINDOW[1] * f0, f0


# -- the command -------------------------------------------------------------------------------
def cmd_fe_frf(args):
    import casadi_hbm as ch
    from ..continuation import ContinuationOptions, check_frequency_range
    from ..harmonics import auto_nt
    from .sector import FESector

    _check_args(args)
    say = _stage(args)
    stages = {}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    fe = read_model(args)
    stages["read_s"] = time.perf_counter() - t0
    if say:
        say(f"read {args.model}: {fe.ndof} DOFs in {stages['read_s']:.2f} s")
    _check_sets(fe, args)
    nb = int(fe.meta["n_sectors"])
    eo = 1 if args.eo is None else args.eo
    check_int("--eo", eo, lo=0, hi=nb - 1, hint=f"the model has {nb} sectors")
    law = _law(fe, args)
    params = {k: v for k, v in (("kt", args.kt), ("kn", args.kn), ("mu", args.mu),
                                ("N0", args.n0), ("A0", args.a0), ("E0", args.e0))
              if v is not None}
    kw = dict(engine_order=eo, contact=tuple(args.contact_sets), law=law,
              force=args.force_set, force_direction=args.force_dir,
              response=args.response_set, params=params)
    if args.damping is not None:
        kw["damping"] = args.damping
    try:
        probe = FESector(fe, **kw)
        n_modes = _n_modes(args, probe.cyclic.n_independent, probe.kept_dofs.size)
        fs = probe if n_modes is None else FESector(fe, n_modes=n_modes, **kw)
    except ValueError as e:
        raise UserError(f"MODEL {args.model}: {e}") from None
    nh = args.nh
    nt = args.nt if args.nt is not None else auto_nt(nh, nb // math.gcd(eo, nb))
    nds = []
    for h in range(nh + 1):
        if fs.nodal_diameter(h) not in nds:
            nds.append(fs.nodal_diameter(h))
    red = {}
    for nd in nds:                               # the ND matrices (and reductions), timed
        t0 = time.perf_counter()
        fs.nd_matrices(nd)
        red[nd] = time.perf_counter() - t0
        if say:
            say(f"ND {nd}: {'reduced' if n_modes is not None else 'matrices'} in "
                f"{red[nd]:.2f} s")
    stages["reduction_s"] = red
    stages["reduction_total_s"] = float(sum(red.values()))
    t0 = time.perf_counter()
    sysm = fs.system()
    res = ch.HBMResidual(sysm, nh=nh, nt=nt)
    p = sysm.p()
    stages["build_s"] = time.perf_counter() - t0
    if say:
        say(f"built the residual ({res.nx} unknowns, Nh = {nh}, Nt = {nt}) in "
            f"{stages['build_s']:.2f} s")
    f_mode = None
    if args.fmin is None or args.fmax is None:
        lo, hi, f_mode = _window(sysm, p, fs)
        fmin = args.fmin if args.fmin is not None else lo
        fmax = args.fmax if args.fmax is not None else hi
        if not fmin < fmax:
            raise UserError(f"--fmin = {fmin:g} must be below --fmax = {fmax:g} (the default "
                            f"window is {lo:g} to {hi:g} Hz)")
    else:
        fmin, fmax = args.fmin, args.fmax
    check_frequency_range(res, p, fmin, fmax, names=("--fmin", "--fmax"))
    if say:
        say(f"tracing {fmin:.4f} to {fmax:.4f} Hz")
    opts = ContinuationOptions(progress=False if (args.quiet or args.json) else None,
                               max_points=args.max_points, condense=_SWITCH[args.condense])
    br = ch.trace_frf(res, p, fmin, fmax, options=opts, check_units=False)
    stages["trace_s"] = br.wall_s
    written, not_written = _write_files(args, br, fs, nh, nt)   # first: a Ctrl-C keeps them
    if br.status == "interrupted":
        where = f"; the points so far are in {', '.join(written)}" if written else ""
        raise Interrupted(f"{br.message}{where}{'; ' + not_written if not_written else ''}")
    if not_written:
        sys.stderr.write(f"casadi-hbm: {not_written}\n")
    t0 = time.perf_counter()
    if br.n_points:
        amp, f_pk = br.peak()[:2]
    else:
        amp, f_pk = float("nan"), float("nan")
    stages["peak_s"] = time.perf_counter() - t0
    # a largest amplitude at an end of the range is no resonance peak: the range is too narrow
    edge = None
    if br.n_points and math.isfinite(f_pk):
        for name, f in (("--fmin", fmin), ("--fmax", fmax)):
            if abs(f_pk - f) <= EDGE_REL * f:
                edge = name
    pd = sysm.param_dict(p)
    out = {"command": "fe-frf", "model": args.model, "name": fe.name, "ndof": fe.ndof,
           "n_independent": fs.cyclic.n_independent, "n_sectors": nb, "engine_order": eo,
           "law": law, "n_pairs": int(fs.blade_nodes.size), "n_modes": n_modes,
           "hbm_dofs": fs.ndof, "nodal_diameters": [fs.nodal_diameter(h) for h in range(nh + 1)],
           "peak_amp_m": amp, "peak_freq_hz": f_pk, "n_points": br.n_points,
           "converged": br.converged, "status": br.status, "message": br.message,
           "nh": nh, "nt": nt, "harmonics": list(res.layout.harmonics),
           "fmin_hz": fmin, "fmax_hz": fmax, "f_bonded_hz": f_mode,
           "kt": pd["kt"], "kn": pd["kn"], "mu": pd["mu"], "n0": pd["N0"], "a0": pd["A0"],
           "e0": pd["E0"], "damping": list(fs.damping) if fe.C is None else None,
           "condensed": bool(br.meta.get("condensed", False)),
           "unknowns": int(br.meta.get("unknowns", res.nx)),
           "newton_iterations": int(br.newton_iterations.sum()) if br.n_points else 0,
           "newton_per_point": float(br.newton_iterations.mean()) if br.n_points else 0.0,
           "peak_at_edge": edge, **stages, "wall_s": time.perf_counter() - t_all}
    if edge:
        sys.stderr.write(f"casadi-hbm: warning: the largest amplitude is at the end of the range "
                         f"({edge} {f_pk:.6g} Hz), not a resonance peak inside it; widen the "
                         f"range past {edge}\n")
    if args.json:
        print(to_json(out))
        return 0 if br.converged else 1
    print(f"model {args.model}: {fe.ndof} DOFs, {nb} sectors, {out['n_pairs']} contact pairs "
          f"({law}), EO {eo}: harmonics 0..{nh} on ND {', '.join(map(str, nds))}; "
          + (f"Craig-Bampton {n_modes} modes per ND" if n_modes is not None else "unreduced")
          + f", {fs.ndof} DOFs per harmonic")
    print(f"read {stages['read_s']:.2f} s; reduction "
          + ", ".join(f"ND {k} {v:.2f} s" for k, v in red.items())
          + f"; residual build {stages['build_s']:.2f} s; trace {stages['trace_s']:.2f} s; "
          f"peak {stages['peak_s']:.2f} s")
    if f_mode is not None:
        print(f"range {fmin:.4f} to {fmax:.4f} Hz around the first forced bonded mode of ND "
              f"{fs.nodal_diameter(1)} at {f_mode:.4f} Hz")
    print(f"{br.status}: {br.message}")
    if br.n_points:
        what = "peak" if br.converged else "INCOMPLETE trace: largest amplitude of the points " \
            "traced (not the curve's peak)"
        print(f"{what}: response amplitude {amp:.6e} m at {f_pk:.5f} Hz; {br.n_points} points, "
              f"{out['newton_iterations']} Newton iterations ({out['newton_per_point']:.2f} per "
              f"point) on {out['unknowns']} {'condensed ' if out['condensed'] else ''}unknowns")
    else:
        print("no points traced, so there is no peak")
    for path in written:
        print(f"wrote {path}")
    return 0 if br.converged else 1


def _write_files(args, br, fs, nh, nt):
    """--csv/--save/--plot as ``frf`` writes them (none if the branch has no points); (paths
    written, note)."""
    title = f"FE sector {fs.fe.name}, EO {fs.engine_order}, Nh = {nh}, Nt = {nt}"
    return _write_frf_files(args, br, title=title, labels=None,
                            ylabel="response amplitude (mm)")


def add_parser(sub):
    """Register ``fe-frf`` on the ``casadi-hbm`` subparsers."""
    from .io import FORMATS, UNIT_SYSTEMS
    from .sector import FESector
    P = FESector.PARAMS
    f = _sub(sub, "fe-frf", "friction frequency response of a tuned FE bladed-disk sector",
             "Trace the friction-damped forced response of a tuned bladed disk from one FE "
             "sector: its K, M (C) matrices from a file with its node sets (contact pairs, "
             "cyclic faces left/right, force, response), the nodal-diameter matrices of every "
             "harmonic (harmonic h on ND h EO mod Nb), Craig-Bampton reduced per ND onto the "
             "contact, force and response DOFs, then harmonic balance and continuation; reports "
             "the time of each stage and the peak amplitude at the response node. MODEL: a "
             "file read by casadi_hbm.fe.io.load_fe_model, or the shipped generator blade or "
             "blade:target_dofs=20000,n_sectors=24,n_contact=50. Ctrl-C keeps the points traced "
             "so far in the --csv/--save/--plot files.")
    f.add_argument("model", metavar="MODEL",
                   help="the FE sector: a file (mtx stem or folder, .mat, .op4, .bdf/.pch "
                        "DMIG, .full) or blade[:key=value,...] (the shipped gmsh + scikit-fem "
                        "sector, extra fe)")
    f.add_argument("--format", choices=FORMATS, default=None,
                   help="the file format (default: from the extension)")
    f.add_argument("--sidecar", metavar="PATH", type=_user_path, default=None,
                   help="the JSON/TOML sidecar with node sets, DOF table, axis, n_sectors, "
                        "contact normal; none: read none (default: <stem>.sets.json or .toml "
                        "beside the model, if there is one)")
    f.add_argument("--units", choices=tuple(UNIT_SYSTEMS), default=None,
                   help="the file's consistent unit system, converted to SI (default: the "
                        "sidecar's, else SI)")
    f.add_argument("--eo", type=int, default=None,
                   help="engine order of the travelling-wave excitation, 0 to Nb - 1: harmonic "
                        "h on nodal diameter h EO mod Nb (default 1)")
    f.add_argument("--contact-sets", metavar="BLADE,DISK", default="contact_blade,contact_disk",
                   help="the two node sets of the contact patch, paired node by node")
    f.add_argument("--law", choices=LAW_CHOICES, default="auto",
                   help="contact law of every pair: friction3d (two tangential directions + "
                        "normal, separation), friction2d (one tangential + normal), jenkins "
                        "(tangential, prescribed normal load); auto: friction3d, or jenkins when "
                        "the contact nodes carry one DOF each")
    f.add_argument("--force-set", metavar="NAME", default="force",
                   help="node set of the excitation E0 cos(w t) on sector 0 (shared by its "
                        "nodes)")
    f.add_argument("--force-dir", metavar="X,Y,Z", default=None,
                   help="direction of the excitation (default: the model's meta "
                        "force_direction, else 0,0,1)")
    f.add_argument("--response-set", metavar="NAME", default="response",
                   help="node set whose largest DOF amplitude is the response (the peak)")
    f.add_argument("--n-modes", type=_n_modes_arg, default="auto",
                   help="Craig-Bampton fixed-interface modes per nodal diameter, >= 0; none: "
                        f"unreduced (up to {UNREDUCED_MAX} independent DOFs); auto: "
                        f"{N_MODES_AUTO}, or none when the sector has at most {N_MODES_AUTO} "
                        "interior DOFs")
    damping = inspect.signature(FESector).parameters["damping"].default
    f.add_argument("--damping", metavar="ALPHA,BETA", default=None,
                   help="Rayleigh damping C = alpha M + beta K, used when the model has no C, "
                        "alpha 1/s, beta s, both >= 0 (default: "
                        f"{','.join(f'{v:g}' for v in damping)})")
    for flag, key, unit in (("--kt", "kt", "tangential stiffness, N/m, > 0"),
                            ("--kn", "kn", "normal stiffness, N/m, >= 0"),
                            ("--mu", "mu", "friction coefficient, > 0"),
                            ("--n0", "N0", "static normal load (preload), N, > 0"),
                            ("--a0", "A0", "normal-load fluctuation amplitude, N, >= 0"),
                            ("--e0", "E0", "excitation amplitude, N, > 0")):
        f.add_argument(flag, type=float, default=None,
                       help=f"the patch's total {unit}, shared by the pairs (default {P[key]:g})")
    f.add_argument("--fmin", type=float, default=None,
                   help=f"start frequency, Hz (default: {WINDOW[0]:g} x the first bonded mode of "
                        "ND EO that the excitation forces)")
    f.add_argument("--fmax", type=float, default=None,
                   help=f"end frequency, Hz, > --fmin (default: {WINDOW[1]:g} x that mode)")
    f.add_argument("--nh", type=int, default=7, help=f"retained harmonics 0..Nh, 1 to {NH_MAX}")
    f.add_argument("--nt", type=_nt_arg, default="auto",
                   help=f"AFT time samples per period Nt, 2 Nh + 1 to {NT_MAX}; auto: the rule "
                        "of frf --nt with the multiple Nb / gcd(EO, Nb)")
    f.add_argument("--condense", choices=("auto", "on", "off"), default="auto",
                   help="solve on the contact coordinates (exact condensation): auto = when it "
                        "pays; on; off")
    f.add_argument("--max-points", type=int, default=5000,
                   help="most points of the branch, >= 2 (status max_points when reached)")
    f.add_argument("--csv", metavar="PATH", type=_user_path, default=None,
                   help="write the branch as CSV, one row per point (default: not written)")
    f.add_argument("--save", metavar="PATH", type=_user_path, default=None,
                   help="write the branch in NumPy .npz format, for casadi_hbm.Branch.load "
                        "(default: not written)")
    f.add_argument("--plot", metavar="PATH", type=_user_path, default=None,
                   help="write a figure of the response; format from the extension (png, pdf, "
                        "svg, ...; none: PNG) (default: not written)")
    _add_json(f)
    f.add_argument("--quiet", action="store_true", help="no progress lines")
    f.set_defaults(func=cmd_fe_frf)
    return f
