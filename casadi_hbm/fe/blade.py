"""A parametric 3D blade-disk sector: gmsh geometry and mesh, scikit-fem linear elasticity.

:func:`blade_sector` builds one sector of a bladed disk of ``n_sectors`` blades around the z
axis and returns it as an :class:`~casadi_hbm.fe.model.FEModel`:

- the **disk sector**: the annular sector ``bore_radius <= r <= rim_radius``, ``|z| <=
  disk_thickness / 2``, ``|theta| <= pi / n_sectors`` (theta from the x axis);
- the **blade**: a plate standing radially on the rim, on the x axis, from the rim to
  ``rim_radius + blade_height``: chord ``chord`` and thickness ``blade_thickness`` at the root,
  both scaled by ``taper`` at the tip (a ruled loft of two rectangles), the chord turned by
  ``stagger_deg`` from the z (axial) direction at the root and by ``stagger_deg + twist_deg``
  at the tip.  Its root face is cut by the rim cylinder, so it lies on the rim;
- the **contact patch**: the blade root face and the rim patch under it are one surface of
  the gmsh model (meshed once: a structured triangle grid), then the blade side's nodes of
  that surface are duplicated, so the blade touches the disk *only* through the contact pairs
  ``"contact_blade"[i] <-> "contact_disk"[i]`` (coincident nodes): the friction root joint.
  Tie the pairs with :func:`bonded` (merged DOFs, exact) or :func:`tie_stiffness` (a penalty)
  for the stuck structure;
- the two **cyclic cut faces** ``"left"`` (theta = -pi/Nb) and ``"right"`` (theta = +pi/Nb)
  are meshed periodically (``gmsh.model.mesh.setPeriodic`` with the rotation by 2 pi / Nb), so
  ``"right"[i]`` is ``"left"[i]`` rotated by +2 pi / Nb about z;
- the **bore** (r = bore_radius) is clamped: its DOFs are removed (``"fixed"`` is empty).

Elements: 10-node (quadratic, P2) tetrahedra by default (``order=2``).  Linear (P1)
tetrahedra lock in bending: a thin blade of linear tets is far too stiff until many elements
span its thickness.  Measured on the default sector (bonded, ND 0, first bending family):
P1 gives 635 / 425 / 397 Hz at 3.1e3 / 3.1e4 / 9.8e4 DOFs, P2 377.3 / 374.9 / 373.6 Hz at
3.3e3 / 3.0e4 / 9.9e4 DOFs (benchmarks/fe_mesh.py): P2 at a few thousand DOFs is closer
than P1 at 1e5.  gmsh meshes first-order
tets; scikit-fem's P2 element adds the mid-edge DOFs on straight edges (subparametric): the
geometry error is the faceting of the bore and rim cylinders (a sagitta of h^2 / (8 r), below
1e-3 of the volume at the coarsest mesh), and straight edges keep the periodicity exact (the
midpoint of a rotated edge is the rotated midpoint).

DOF table: gmsh's node tags for the mesh vertices; the blade-side copies of the contact
vertices get the tags after gmsh's largest, and each P2 mid-edge DOF triple a synthetic node id
after those, with its mid-edge point (scikit-fem's ``doflocs``) as coordinates.  Directions
1, 2, 3 = x, y, z.  Units SI.
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp

from .._validate import check_int, check_real
from .model import FEModel

__all__ = ["blade_sector", "bonded", "tie_stiffness", "assemble_elasticity", "DEFAULTS"]

DEFAULTS = dict(
    n_sectors=24, E=2.1e11, nu=0.3, rho=7850.0, bore_radius=0.10, rim_radius=0.20,
    disk_thickness=0.04, blade_height=0.12, chord=0.04, blade_thickness=0.006,
    stagger_deg=30.0, twist_deg=10.0, taper=0.8, n_contact=50, order=2, blade_refine=2.0,
    refine_patch=False,
)
"""The default parameters of :func:`blade_sector` (a steel disk of 24 blades, SI units)."""

# DOFs per (disk-volume / h^3 + blade-volume / h_blade^3) of P2 (P1) tets on the default
# geometry at 1e5 DOFs (the first guess of the size; the count corrects it)
_DOFS_PER_CELL = {1: 3.5, 2: 28.0}


def _need(module):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"casadi_hbm.fe.blade needs {module!r}: pip install "
                          f"\"casadi-hbm[fe]\"") from None


def _check_params(p):
    check_int("n_sectors", p["n_sectors"], lo=3, hi=360)
    check_real("E", p["E"], lo=0.0, lo_open=True, hint="Young's modulus, Pa")
    check_real("nu", p["nu"], lo=0.0, hi=0.5, hi_open=True, hint="Poisson's ratio")
    check_real("rho", p["rho"], lo=0.0, lo_open=True, hint="density, kg/m^3")
    check_real("bore_radius", p["bore_radius"], lo=0.0, lo_open=True, hint="m")
    check_real("rim_radius", p["rim_radius"], lo=p["bore_radius"], lo_open=True,
               hint="m, above bore_radius")
    for k in ("disk_thickness", "blade_height", "chord", "blade_thickness"):
        check_real(k, p[k], lo=0.0, lo_open=True, hint="m")
    check_real("stagger_deg", p["stagger_deg"], lo=-60.0, hi=60.0)
    check_real("twist_deg", p["twist_deg"], lo=-45.0, hi=45.0)
    check_real("taper", p["taper"], lo=0.2, hi=1.0)
    check_int("n_contact", p["n_contact"], lo=4, hi=5000, hint="contact pairs at least")
    check_int("order", p["order"], lo=1, hi=2, hint="1 = linear, 2 = quadratic tetrahedra")
    check_real("blade_refine", p["blade_refine"], lo=1.0, hi=8.0,
               hint="disk mesh size / blade mesh size")
    if p["blade_thickness"] > 0.5 * p["chord"]:
        raise ValueError(f"blade_thickness = {p['blade_thickness']:g} is out of range; allowed "
                         f"(0, {0.5 * p['chord']:g}] (half the chord: a plate)")
    # the blade's root footprint must lie on the rim of the sector
    phi = math.radians(p["stagger_deg"])
    half_ax = 0.5 * (p["chord"] * abs(math.cos(phi)) + p["blade_thickness"] * abs(math.sin(phi)))
    if half_ax > 0.5 * p["disk_thickness"]:
        raise ValueError(f"chord = {p['chord']:g} at stagger_deg = {p['stagger_deg']:g} spans "
                         f"{2 * half_ax:g} m axially: it must fit on the rim, allowed up to "
                         f"disk_thickness = {p['disk_thickness']:g} m")
    half_tan = 0.5 * (p["chord"] * abs(math.sin(phi)) + p["blade_thickness"] * abs(math.cos(phi)))
    room = p["rim_radius"] * math.sin(math.pi / p["n_sectors"])
    if half_tan > 0.9 * room:
        raise ValueError(f"the blade root spans {2 * half_tan:g} m tangentially: allowed up to "
                         f"{1.8 * room:g} m (90 % of the rim arc of one of n_sectors = "
                         f"{p['n_sectors']} sectors); reduce chord or stagger_deg")


def _volumes(p):
    a = 2.0 * math.pi / p["n_sectors"]
    vd = 0.5 * a * (p["rim_radius"] ** 2 - p["bore_radius"] ** 2) * p["disk_thickness"]
    vb = p["blade_height"] * p["chord"] * p["blade_thickness"] * (1 + p["taper"] ** 2) / 2
    return vd, vb


def _size_for(p, target_dofs):
    """The disk mesh size h (m) whose estimated DOF count is ``target_dofs``."""
    vd, vb = _volumes(p)
    cells = target_dofs / _DOFS_PER_CELL[p["order"]]
    return ((vd + vb * p["blade_refine"] ** 3) / cells) ** (1.0 / 3.0)


def blade_sector(n_sectors: int = 24, target_dofs: int | None = 20000, *,
                 mesh_size: float | None = None, order: int = 2, E: float = 2.1e11,
                 nu: float = 0.3, rho: float = 7850.0, bore_radius: float = 0.10,
                 rim_radius: float = 0.20, disk_thickness: float = 0.04,
                 blade_height: float = 0.12, chord: float = 0.04,
                 blade_thickness: float = 0.006, stagger_deg: float = 30.0,
                 twist_deg: float = 10.0, taper: float = 0.8, n_contact: int = 50,
                 blade_refine: float = 2.0, refine_patch: bool = False,
                 clamp_bore: bool = True,
                 name: str = "blade_sector") -> FEModel:
    """One sector of a bladed disk with a root contact patch as an :class:`FEModel`
    (module docstring).

    Mesh density: ``target_dofs`` (about that many DOFs, within 5 %: the mesh size is
    estimated, then corrected from the meshes' DOF counts) or ``mesh_size`` (the disk's
    element size h in m; the blade's is h / ``blade_refine``), not both.  ``n_contact``: the
    least number of contact pairs: the patch is the coarsest structured grid with that many
    nodes (P2: vertices and mid-edge points), the same at every mesh density, so a model
    reduced onto the contact has the same interface at every size; ``refine_patch=True`` also
    refines it to the blade's element size (more pairs on fine meshes).  ``clamp_bore=False``
    keeps the bore's DOFs (a free sector: 6 rigid modes of the disk, 6 of the loose blade;
    its bore nodes are the set ``"bore"``).  Node set ``"blade"``: every node of the blade.

    ``meta``: ``axis`` (0, 0, 1), ``n_sectors``, ``contact_normal`` (radial, disk -> blade,
    at the patch centre), ``contact_normals`` (per pair, radial), ``contact_areas`` (per pair:
    the patch area lumped on its nodes, summing to the patch area: nodal normal loads of a
    uniform pressure p are p * area), ``volume`` (gmsh's mesh volume), ``volume_cad`` (the
    geometry's), ``mesh_size``, ``timings`` (s: geometry+mesh, assembly), ``source``."""
    p = dict(n_sectors=n_sectors, E=E, nu=nu, rho=rho, bore_radius=bore_radius,
             rim_radius=rim_radius, disk_thickness=disk_thickness, blade_height=blade_height,
             chord=chord, blade_thickness=blade_thickness, stagger_deg=stagger_deg,
             twist_deg=twist_deg, taper=taper, n_contact=n_contact, order=order,
             blade_refine=blade_refine, refine_patch=refine_patch)
    _check_params(p)
    for k, v in (("clamp_bore", clamp_bore), ("refine_patch", refine_patch)):
        if not isinstance(v, bool):
            raise ValueError(f"{k} must be True or False, got {v!r}")
    if (target_dofs is None) == (mesh_size is None):
        if mesh_size is not None:
            raise ValueError("give target_dofs or mesh_size, not both (target_dofs=None to "
                             "use mesh_size)")
        raise ValueError("give target_dofs or mesh_size")
    if mesh_size is not None:
        h = check_real("mesh_size", mesh_size, lo=2e-4, hi=p["rim_radius"] - p["bore_radius"],
                       hint="m, the disk's element size; up to rim_radius - bore_radius")
    else:
        t = check_int("target_dofs", target_dofs, lo=1000, hi=20_000_000)
        h = _size_for(p, t)
        h = min(h, p["rim_radius"] - p["bore_radius"])
    _need("gmsh")
    _need("skfem")
    t0 = time.perf_counter()
    mesh = _mesh(p, h)
    if target_dofs is not None:
        # the DOFs per cell fall with the size (the surfaces' share): correct h from the
        # count, a few meshing passes (each far cheaper than the assembly)
        for _ in range(6):
            n0 = _count_dofs(mesh, p["order"])
            if abs(n0 / target_dofs - 1.0) <= 0.05:
                break
            h = min(h * (n0 / target_dofs) ** (1.0 / 3.0), p["rim_radius"] - p["bore_radius"])
            mesh = _mesh(p, h)
    t1 = time.perf_counter()
    fe = _assemble(p, mesh, clamp_bore, name)
    t2 = time.perf_counter()
    fe.meta["mesh_size"] = h
    fe.meta["timings"] = {"mesh": t1 - t0, "assembly": t2 - t1}
    fe.meta["source"] = {"generator": "casadi_hbm.fe.blade.blade_sector",
                         "parameters": dict(p, target_dofs=target_dofs, mesh_size=mesh_size,
                                            clamp_bore=clamp_bore)}
    return fe


# ---------------------------------------------------------------------------------- gmsh --

def _mesh(p, h):
    """gmsh geometry and first-order tet mesh: a dict of plain arrays (gmsh finalized)."""
    import gmsh
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    prev = gmsh.model.getCurrent() if not own else None
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.Verbosity", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("casadi_hbm_blade_sector")
        return _build(gmsh, p, h)
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.remove()
            if prev:
                gmsh.model.setCurrent(prev)


def _section(occ, x, phi, chord, th):
    cy, cz = math.sin(phi), math.cos(phi)      # chord direction in (y, z)
    ty, tz = math.cos(phi), -math.sin(phi)     # thickness direction
    pts = [occ.addPoint(x, s * chord / 2 * cy + t * th / 2 * ty,
                        s * chord / 2 * cz + t * th / 2 * tz)
           for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return occ.addWire([occ.addLine(pts[k], pts[(k + 1) % 4]) for k in range(4)])


def _build(gmsh, p, h):
    occ = gmsh.model.occ
    nb = p["n_sectors"]
    a = 2.0 * math.pi / nb
    rb, rr, td = p["bore_radius"], p["rim_radius"], p["disk_thickness"]
    H, c, tb = p["blade_height"], p["chord"], p["blade_thickness"]
    phi0, phi1 = math.radians(p["stagger_deg"]), math.radians(p["stagger_deg"] + p["twist_deg"])
    hb = h / p["blade_refine"]
    for k, v in {"Mesh.Algorithm": 6, "Mesh.Algorithm3D": 1, "Mesh.Optimize": 1,
                 "Mesh.OptimizeNetgen": 0, "Mesh.RandomFactor": 1e-9, "Mesh.ElementOrder": 1,
                 "Mesh.MeshSizeFromPoints": 0, "Mesh.MeshSizeFromCurvature": 0,
                 "Mesh.MeshSizeExtendFromBoundary": 1, "Mesh.MeshSizeMax": h,
                 "Mesh.MeshSizeMin": 0.0, "Geometry.OCCBooleanPreserveNumbering": 1}.items():
        gmsh.option.setNumber(k, v)

    outer = occ.addCylinder(0, 0, -td / 2, 0, 0, td, rr, angle=a)
    inner = occ.addCylinder(0, 0, -td / 2, 0, 0, td, rb, angle=a)
    disk, _ = occ.cut([(3, outer)], [(3, inner)])
    occ.rotate(disk, 0, 0, 0, 0, 0, 1, -a / 2)
    # the loft starts below the rim (inside the disk) and is cut by the rim cylinder, whose
    # seam is turned to -x, away from the blade root
    x0 = rr * math.cos(a / 2) - 0.25 * td
    frac0 = (x0 - rr) / H                      # the twist and taper are linear in height
    w0 = _section(occ, x0, phi0 + frac0 * (phi1 - phi0), c * (1 + frac0 * (p["taper"] - 1)),
                  tb * (1 + frac0 * (p["taper"] - 1)))
    w1 = _section(occ, rr + H, phi1, c * p["taper"], tb * p["taper"])
    loft = occ.addThruSections([w0, w1], makeSolid=True, makeRuled=True)
    tool = occ.addCylinder(0, 0, -2 * td, 0, 0, 4 * td, rr)
    occ.rotate([(3, tool)], 0, 0, 0, 0, 0, 1, math.pi)
    blade, _ = occ.cut(loft, [(3, tool)])
    _, fmap = occ.fragment(disk, blade)
    occ.synchronize()
    (vdisk,), (vblade,) = [t for _, t in fmap[0]], [t for _, t in fmap[1]]
    bd = {t for _, t in gmsh.model.getBoundary([(3, vdisk)], oriented=False)}
    bbl = {t for _, t in gmsh.model.getBoundary([(3, vblade)], oriented=False)}
    shared = sorted(bd & bbl)
    if len(shared) != 1:
        raise RuntimeError(f"the blade root must be one face shared with the disk, got {shared}")
    patch = shared[0]
    left = right = bore = None
    for s in sorted(bd - bbl):
        cx, cy_, cz = occ.getCenterOfMass(2, s)
        u0, u1 = gmsh.model.getParametrizationBounds(2, s)
        pts = np.array(gmsh.model.getValue(2, s, [
            u0[0] + f * (u1[0] - u0[0]) if k == 0 else u0[1] + g * (u1[1] - u0[1])
            for f, g in ((0.3, 0.4), (0.7, 0.6)) for k in (0, 1)])).reshape(-1, 3)
        r = np.hypot(pts[:, 0], pts[:, 1])
        th = np.arctan2(pts[:, 1], pts[:, 0])
        if np.allclose(r, rb, rtol=1e-9, atol=0):
            bore = s
        elif np.allclose(th, -a / 2, atol=1e-9):
            left = s
        elif np.allclose(th, a / 2, atol=1e-9):
            right = s
    if None in (left, right, bore):
        raise RuntimeError("could not find the bore and the cyclic cut faces of the disk")
    Q = np.array([[math.cos(a), -math.sin(a), 0, 0], [math.sin(a), math.cos(a), 0, 0],
                  [0, 0, 1, 0], [0, 0, 0, 1]])
    gmsh.model.mesh.setPeriodic(2, [right], [left], Q.ravel().tolist())

    # sizes: h in the disk, h / blade_refine in the blade (and on its faces); the patch is a
    # structured grid fine enough for n_contact nodes and no coarser than the blade
    f_blade = gmsh.model.mesh.field.add("Constant")
    gmsh.model.mesh.field.setNumbers(f_blade, "VolumesList", [vblade])
    gmsh.model.mesh.field.setNumber(f_blade, "VIn", hb)
    gmsh.model.mesh.field.setNumber(f_blade, "VOut", h)
    gmsh.model.mesh.field.setNumber(f_blade, "IncludeBoundary", 1)
    gmsh.model.mesh.field.setAsBackgroundMesh(f_blade)
    curves = [t for _, t in gmsh.model.getBoundary([(2, patch)], oriented=False)]
    lengths = [occ.getMass(1, t) for t in curves]
    lc = max(lengths)
    lt = min(lengths)
    per = (lambda n1, n2: (2 * n1 - 1) * (2 * n2 - 1)) if p["order"] == 2 else \
        (lambda n1, n2: n1 * n2)

    def grid(s):
        return math.ceil(lc / s - 1e-9) + 1, max(2, math.ceil(lt / s - 1e-9) + 1)

    s = lc
    while per(*grid(s)) < p["n_contact"]:      # the coarsest grid with n_contact nodes
        s *= 0.95
    if p["refine_patch"]:
        s = min(s, hb)
    n1, n2 = grid(s)
    for t, L in zip(curves, lengths):
        gmsh.model.mesh.setTransfiniteCurve(t, n1 if L > 0.5 * (lc + lt) else n2)
    gmsh.model.mesh.setTransfiniteSurface(patch)
    gmsh.model.mesh.generate(3)

    tags, xyz, _ = gmsh.model.mesh.getNodes()
    xyz = xyz.reshape(-1, 3)
    out = {"tags": tags.astype(np.int64), "xyz": xyz, "patch_spacing": s, "h": h}
    for key, v in (("disk", vdisk), ("blade", vblade)):
        et, _, en = gmsh.model.mesh.getElements(3, v)
        if len(et) != 1 or et[0] != 4:
            raise RuntimeError(f"the {key} volume must be meshed with 4-node tets only")
        out[key] = en[0].astype(np.int64).reshape(-1, 4)
        etags = gmsh.model.mesh.getElements(3, v)[1][0]
        out[key + "_volume"] = float(np.sum(gmsh.model.mesh.getElementQualities(etags,
                                                                               "volume")))
        out[key + "_volume_cad"] = occ.getMass(3, v)
    for key, sf in (("left", left), ("right", right), ("bore", bore), ("patch", patch)):
        et, _, en = gmsh.model.mesh.getElements(2, sf)
        out[key + "_tri"] = en[0].astype(np.int64).reshape(-1, 3)
        out[key + "_nodes"] = gmsh.model.mesh.getNodes(2, sf, includeBoundary=True)[0].astype(
            np.int64)
    _, slave, master, aff = gmsh.model.mesh.getPeriodicNodes(2, right)
    master, slave = np.asarray(master, dtype=np.int64), np.asarray(slave, dtype=np.int64)
    order = np.argsort(master)                 # gmsh's order of the pairs varies from run to run
    out["periodic"] = (master[order], slave[order])
    out["affine"] = np.asarray(aff).reshape(4, 4)
    return out


def _count_dofs(mesh, order):
    """The DOF count of a mesh before the duplication and clamping (for the size correction)."""
    t = np.vstack([mesh["disk"], mesh["blade"]])
    nv = np.unique(t).size
    if order == 1:
        return 3 * nv
    e = np.sort(t[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), axis=1)
    ne = np.unique(e[:, 0] * (t.max() + 1) + e[:, 1]).size
    return 3 * (nv + ne)


# ----------------------------------------------------------------------------- assembly --

def _assemble(p, g, clamp_bore, name):
    import skfem

    tags, xyz = g["tags"], g["xyz"]
    nmax = int(tags.max())
    pos = np.full(nmax + 1, -1, dtype=np.int64)
    pos[tags] = np.arange(tags.size)
    # the blade side's copies of the patch nodes: new vertices, new tags after gmsh's
    cnodes = np.unique(g["patch_nodes"])
    dup_tag = np.full(nmax + 1, -1, dtype=np.int64)
    dup_tag[cnodes] = nmax + 1 + np.arange(cnodes.size)
    vert_tag = np.concatenate([tags, dup_tag[cnodes]])
    vert_xyz = np.vstack([xyz, xyz[pos[cnodes]]])
    vpos = np.full(nmax + 1 + cnodes.size, -1, dtype=np.int64)
    vpos[vert_tag] = np.arange(vert_tag.size)
    blade_t = g["blade"].copy()
    on = dup_tag[blade_t] >= 0
    blade_t[on] = dup_tag[blade_t[on]]
    t_all = vpos[np.vstack([g["disk"], blade_t])]
    used = np.unique(t_all)
    if used.size != vert_tag.size:         # gmsh nodes of no tet (none expected): drop them
        keep = np.zeros(vert_tag.size, dtype=bool)
        keep[used] = True
        remap = np.cumsum(keep) - 1
        t_all, vert_tag, vert_xyz = remap[t_all], vert_tag[keep], vert_xyz[keep]
        vpos[:] = -1
        vpos[vert_tag] = np.arange(vert_tag.size)
    mesh = skfem.MeshTet(vert_xyz.T.copy(), t_all.T.copy())
    elem = skfem.ElementTetP2() if p["order"] == 2 else skfem.ElementTetP1()
    K, M, sdofs = assemble_elasticity(mesh, elem, p["E"], p["nu"], p["rho"])

    # nodes: vertices (gmsh tags, copies) and P2 mid-edge points (synthetic ids); node row k
    # carries the DOFs 3 s + (0, 1, 2) of its scalar DOF s
    nv = vert_tag.size
    node_s = [sdofs.nodal_dofs[0]]
    node_ids = [vert_tag]
    edge_key = None
    if p["order"] == 2:
        ne = mesh.edges.shape[1]
        first = int(vert_tag.max()) + 1
        node_ids.append(first + np.arange(ne, dtype=np.int64))
        node_s.append(sdofs.edge_dofs[0])
        edge_key = {(int(a), int(b)): i for i, (a, b) in enumerate(np.sort(mesh.edges, 0).T)}
    node_s = np.concatenate(node_s)
    node_dofs = 3 * node_s[:, None] + np.arange(3)
    coords = np.empty((node_s.size, 3))
    coords[:nv] = vert_xyz
    if p["order"] == 2:
        coords[nv:] = 0.5 * (vert_xyz[mesh.edges[0]] + vert_xyz[mesh.edges[1]])
    node_ids = np.concatenate(node_ids)

    def edge_nodes(tri_v):
        """Node ids of the mid-edge points of triangles given by vertex indices (k, 3),
        in the order of the unique sorted edges."""
        e = np.sort(tri_v[:, [[0, 1], [1, 2], [0, 2]]].reshape(-1, 2), axis=1)
        e = np.unique(e, axis=0)
        return e, np.array([nv + edge_key[(int(a), int(b))] for a, b in e], dtype=np.int64)

    # contact pairs: the patch vertices and their copies, then the patch's mid-edge points
    tri_d = vpos[g["patch_tri"]]
    c_disk = [vpos[cnodes]]
    c_blade = [vpos[dup_tag[cnodes]]]
    if p["order"] == 2:
        ed, idd = edge_nodes(tri_d)
        idb = np.array([nv + edge_key[tuple(sorted((int(vpos[dup_tag[vert_tag[a]]]),
                                                    int(vpos[dup_tag[vert_tag[b]]]))))]
                        for a, b in ed], dtype=np.int64)
        c_disk.append(idd)
        c_blade.append(idb)
    c_disk, c_blade = np.concatenate(c_disk), np.concatenate(c_blade)   # node-row indices

    # cyclic faces: gmsh's periodic vertex pairs, then the mid-edge points of paired edges
    master, slave = g["periodic"]
    l_rows, r_rows = [vpos[master]], [vpos[slave]]
    if p["order"] == 2:
        pair = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        pair[master] = slave
        el, idl = edge_nodes(vpos[g["left_tri"]])
        idr = np.array([nv + edge_key[tuple(sorted((int(vpos[pair[vert_tag[a]]]),
                                                    int(vpos[pair[vert_tag[b]]]))))]
                        for a, b in el], dtype=np.int64)
        l_rows.append(idl)
        r_rows.append(idr)
    l_rows, r_rows = np.concatenate(l_rows), np.concatenate(r_rows)

    # clamped: every DOF on the bore's facets
    fixed_rows = np.zeros(node_ids.size, dtype=bool)
    if clamp_bore:
        fixed_rows[vpos[np.unique(g["bore_nodes"])]] = True
        if p["order"] == 2:
            fixed_rows[edge_nodes(vpos[g["bore_tri"]])[1]] = True

    # force: the blade vertex nearest the leading edge at 80 % height; response: the blade
    # vertex nearest the tip's leading-edge corner
    rr, H = p["rim_radius"], p["blade_height"]
    phi1 = math.radians(p["stagger_deg"] + p["twist_deg"])
    blade_v = np.unique(t_all[g["disk"].shape[0]:])
    blade_v = blade_v[~fixed_rows[blade_v]]
    xb = coords[blade_v]
    blade_edges = np.zeros(0, dtype=np.int64)       # the blade's P2 mid-edge points
    if p["order"] == 2:
        tb = t_all[g["disk"].shape[0]:]
        e = np.sort(tb[:, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]].reshape(-1, 2), 1)
        blade_edges = np.array([nv + edge_key[(int(a), int(b))] for a, b in np.unique(e, axis=0)],
                               dtype=np.int64)

    def nearest(x, y, z):
        return blade_v[int(np.argmin(np.sum((xb - (x, y, z)) ** 2, axis=1)))]

    f08 = 0.8
    phi08 = math.radians(p["stagger_deg"] + f08 * p["twist_deg"])
    c08 = p["chord"] * (1 + f08 * (p["taper"] - 1))
    force_row = nearest(rr + f08 * H, -c08 / 2 * math.sin(phi08), -c08 / 2 * math.cos(phi08))
    ct = p["chord"] * p["taper"]
    tt = p["blade_thickness"] * p["taper"]
    resp_row = nearest(rr + H, -ct / 2 * math.sin(phi1) - tt / 2 * math.cos(phi1),
                       -ct / 2 * math.cos(phi1) + tt / 2 * math.sin(phi1))

    # the DOF table, the clamped DOFs removed
    keep_rows = np.flatnonzero(~fixed_rows)
    dof_idx = node_dofs[keep_rows].ravel()             # global skfem dof of (node, dir)
    dofs = np.column_stack([np.repeat(node_ids[keep_rows], 3),
                            np.tile(np.arange(1, 4), keep_rows.size)])
    K = K[dof_idx][:, dof_idx].tocsr()
    M = M[dof_idx][:, dof_idx].tocsr()
    K = 0.5 * (K + K.T)
    M = 0.5 * (M + M.T)

    lr_keep = ~fixed_rows[l_rows]
    if not np.array_equal(lr_keep, ~fixed_rows[r_rows]):
        raise RuntimeError("the bore clamp is not periodic")
    l_rows, r_rows = l_rows[lr_keep], r_rows[lr_keep]
    a = 2.0 * math.pi / p["n_sectors"]
    Qr = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    err = np.abs(coords[l_rows] @ Qr.T - coords[r_rows]).max()
    if err > 1e-9 * p["rim_radius"] + 1e-12:
        raise RuntimeError(f"right face != left face rotated: {err:.3g} m")
    cerr = np.abs(coords[c_disk] - coords[c_blade]).max()
    if cerr > 1e-12 * p["rim_radius"]:
        raise RuntimeError(f"contact pairs not coincident: {cerr:.3g} m")

    xc = coords[c_disk]
    normals = np.column_stack([xc[:, 0], xc[:, 1], np.zeros(len(xc))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centre = xc.mean(axis=0)
    n0 = np.array([centre[0], centre[1], 0.0])
    n0 /= np.linalg.norm(n0)
    areas = _lumped_areas(coords, tri_d, c_disk, p["order"], edge_nodes)

    meta = {"axis": (0.0, 0.0, 1.0), "n_sectors": p["n_sectors"],
            "contact_normal": tuple(float(v) for v in n0), "contact_normals": normals,
            "contact_areas": areas, "patch_area": float(areas.sum()),
            "volume": g["disk_volume"] + g["blade_volume"],
            "volume_cad": g["disk_volume_cad"] + g["blade_volume_cad"],
            "element": "P2 tetrahedra (10 nodes)" if p["order"] == 2 else "P1 tetrahedra",
            "n_elements": int(t_all.shape[0]), "patch_spacing": g["patch_spacing"],
            "units": "SI"}
    sets = {"left": node_ids[l_rows], "right": node_ids[r_rows],
            "contact_blade": node_ids[c_blade], "contact_disk": node_ids[c_disk],
            "force": node_ids[[force_row]], "response": node_ids[[resp_row]],
            "fixed": np.zeros(0, dtype=np.int64),
            "blade": node_ids[np.unique(np.concatenate([blade_v, c_blade, blade_edges]))],
            "bore": node_ids[np.flatnonzero(fixed_rows)] if not clamp_bore else
            np.zeros(0, dtype=np.int64)}
    if not clamp_bore:
        bore_rows = np.zeros(node_ids.size, dtype=bool)
        bore_rows[vpos[np.unique(g["bore_nodes"])]] = True
        if p["order"] == 2:
            bore_rows[edge_nodes(vpos[g["bore_tri"]])[1]] = True
        sets["bore"] = node_ids[np.flatnonzero(bore_rows)]
    return FEModel(K=K, M=M, dofs=dofs, node_sets=sets, nodes=node_ids[keep_rows],
                   coords=coords[keep_rows], name=name, meta=meta)


def assemble_elasticity(mesh, elem, E, nu, rho, chunk=8192):
    """Isotropic linear elasticity ``(K, M, dofs)``: stiffness and consistent mass (csr) of the
    vector field of the scalar scikit-fem element ``elem`` on ``mesh``, DOF ``3 s + a`` =
    direction a of scalar DOF s (``dofs``: the scalar ``skfem.assembly.Dofs``).  Vectorised over
    chunks of elements (scikit-fem's scalar basis: values, gradients, quadrature weights):
    K_e[ia, jb] = int lam d_a phi_i d_b phi_j + mu (d_b phi_i d_a phi_j + delta_ab grad phi_i
    . grad phi_j), M_e[ia, jb] = delta_ab int rho phi_i phi_j (the weak form of
    skfem.models.elasticity.linear_elasticity, without its per-pair Python loop)."""
    skfem = _need("skfem")
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    dofs = skfem.assembly.Dofs(mesh, elem)
    nel = mesh.t.shape[1]
    ns = dofs.N
    n = 3 * ns
    eye = np.eye(3)
    Ks, Ms = [], []                  # partial sums, binary-counter merged
    for c0 in range(0, nel, chunk):
        idx = np.arange(c0, min(nel, c0 + chunk))
        b = skfem.CellBasis(mesh, elem, elements=idx, dofs=dofs)
        dx = b.dx                                              # (e, q)
        G = np.stack([np.asarray(f[0].grad) for f in b.basis])  # (i, a, e, q)
        V = np.stack([np.asarray(f[0]) for f in b.basis])      # (i, e, q)
        Gw = G * dx
        A = np.einsum("iaeq,jbeq->eiajb", Gw, G, optimize=True)   # int d_a phi_i d_b phi_j
        L = np.einsum("ieq,jeq->eij", V * dx, V, optimize=True)    # int phi_i phi_j
        Ke = lam * A + mu * A.transpose(0, 3, 2, 1, 4) + mu * np.einsum(
            "eicjc,ab->eiajb", A, eye, optimize=True)
        Me = rho * np.einsum("eij,ab->eiajb", L, eye, optimize=True)
        nb = G.shape[0]
        ed = b.element_dofs.T                                    # (e, i) scalar dofs
        g = (3 * ed[:, :, None] + np.arange(3)).reshape(len(idx), 3 * nb)
        r = np.repeat(g, 3 * nb, axis=1).ravel()
        cc = np.tile(g, (1, 3 * nb)).ravel()
        del A, L, G, V, Gw, b
        _push(Ks, sp.csr_matrix((Ke.reshape(-1), (r, cc)), shape=(n, n)))
        del Ke
        _push(Ms, sp.csr_matrix((Me.reshape(-1), (r, cc)), shape=(n, n)))
        del Me, r, cc
    return _total(Ks), _total(Ms), dofs


def _push(stack, A):
    """Add a chunk's matrix to a stack of partial sums of 1, 2, 4, ... chunks, merging equal
    ones (n log n work, not the n^2 of a running sum, and at most log n partial sums held)."""
    level = 0
    while stack and stack[-1][0] == level:
        A = stack.pop()[1] + A
        level += 1
    stack.append((level, A))


def _total(stack):
    A = stack.pop()[1]
    while stack:
        A = stack.pop()[1] + A
    return A.tocsr()


def _lumped_areas(coords, tri_v, c_rows, order, edge_nodes):
    """The patch area lumped on its nodes (HRZ: the diagonal of the surface mass matrix
    scaled to the area), in the order of ``c_rows``."""
    x = coords[tri_v]                                    # (k, 3, 3) straight triangles
    A = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    w = {}
    if order == 1:
        for k in range(3):                               # P1 diagonal: A/6 each, sum A/2
            for r, a in zip(tri_v[:, k], A):
                w[int(r)] = w.get(int(r), 0.0) + a / 3.0
    else:
        # P2 triangle mass diagonal: corners A/30 (x 3), mid-edges 8 A/45 (x 3): sum 3A/5
        s = 3 * (1 / 30) + 3 * (8 / 45)
        e = np.sort(tri_v[:, [[0, 1], [1, 2], [0, 2]]], axis=2)
        ue, ids = edge_nodes(tri_v)
        key = {(int(a), int(b)): int(i) for (a, b), i in zip(ue, ids)}
        for k in range(3):
            for r, a in zip(tri_v[:, k], A):
                w[int(r)] = w.get(int(r), 0.0) + a * (1 / 30) / s
            for (ea, eb), a in zip(e[:, k], A):
                r = key[(int(ea), int(eb))]
                w[r] = w.get(r, 0.0) + a * (8 / 45) / s
    return np.array([w[int(r)] for r in c_rows])


# ------------------------------------------------------------------------ bonded contact --

def _pair_dofs(fe, blade, disk):
    ib = fe.dof_index(blade)
    idk = fe.dof_index(disk)
    if ib.shape != idk.shape:
        raise ValueError(f"node sets {blade!r} and {disk!r} must pair i <-> i: they have "
                         f"{ib.shape[0]} and {idk.shape[0]} nodes")
    return ib.ravel(), idk.ravel()


def bonded(fe: FEModel, blade: str = "contact_blade", disk: str = "contact_disk") -> FEModel:
    """The stuck (welded) structure: every blade-side contact DOF merged into its disk-side
    twin (``u_blade = u_disk``, exact; the conformal mesh of one body).  The blade set is
    dropped (its nodes have no DOFs left); the other sets and ``meta`` are kept."""
    ib, idk = _pair_dofs(fe, blade, disk)
    n = fe.ndof
    keep = np.ones(n, dtype=bool)
    keep[ib] = False
    col = -np.ones(n, dtype=np.int64)
    col[keep] = np.arange(int(keep.sum()))
    col[ib] = col[idk]
    T = sp.csr_matrix((np.ones(n), (np.arange(n), col)), shape=(n, int(keep.sum())))
    K = (T.T @ fe.K @ T).tocsr()
    M = (T.T @ fe.M @ T).tocsr()
    C = None if fe.C is None else (T.T @ fe.C @ T).tocsr()
    gone = set(fe.node_set(blade).tolist())
    sets = {k: v for k, v in fe.node_sets.items() if k != blade}
    sets = {k: np.array([x for x in v.tolist() if x not in gone], dtype=np.int64)
            for k, v in sets.items()}
    nodes, coords = fe.nodes, fe.coords
    if nodes is not None:
        m = ~np.isin(nodes, list(gone))
        nodes, coords = nodes[m], coords[m]
    meta = dict(fe.meta, bonded=f"{blade} merged into {disk}")
    return FEModel(K=K, M=M, C=C, dofs=fe.dofs[keep], node_sets=sets, nodes=nodes,
                   coords=coords, name=fe.name + "_bonded", meta=meta)


def tie_stiffness(fe: FEModel, k: float, blade: str = "contact_blade",
                  disk: str = "contact_disk") -> sp.csr_matrix:
    """The penalty stiffness tying each contact pair in x, y and z by a spring ``k`` (N/m),
    ``ndof x ndof``: add it to K (``CyclicSector.matrices(nd, extra_stiffness=...)``)."""
    k = check_real("k", k, lo=0.0, lo_open=True, hint="N/m")
    ib, idk = _pair_dofs(fe, blade, disk)
    r = np.concatenate([ib, idk, ib, idk])
    c = np.concatenate([ib, idk, idk, ib])
    v = np.concatenate([np.full(ib.size, k), np.full(ib.size, k), np.full(ib.size, -k),
                        np.full(ib.size, -k)])
    return sp.csr_matrix((v, (r, c)), shape=(fe.ndof, fe.ndof))
