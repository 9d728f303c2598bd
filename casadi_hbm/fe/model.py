"""The finite-element model container: sparse M, K (and C), the DOF table and named node sets.

Every FE path of casadi_hbm goes through :class:`FEModel`: the file readers (``fe.io``), the
shipped parametric blade-disk sector (``fe.blade``), the Craig-Bampton reduction
(``fe.reduction``) and the cyclic sector (``fe.cyclic``).

The DOF table ``dofs`` is an ``(n, 2)`` integer array: row i is ``(node id, direction)`` of
global DOF i, with directions 1, 2, 3 the translations x, y, z and 4, 5, 6 the rotations (the
Nastran/Ansys numbering).  ``coords`` holds the node coordinates ``(nnodes, 3)`` in the order of
``nodes`` (optional: a file without geometry gives none; the cyclic sector then needs its
boundary pairs given, not found).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

DIRECTIONS = {"x": 1, "y": 2, "z": 3, "rx": 4, "ry": 5, "rz": 6}
"""Direction names and their numbers in the DOF table."""


def _square(name, A, n=None):
    if A is None:
        return None
    A = sp.csr_matrix(A, dtype=float)
    if A.shape[0] != A.shape[1] or (n is not None and A.shape[0] != n):
        want = f"{n}x{n}" if n is not None else "square"
        raise ValueError(f"{name} must be {want}, got shape {A.shape}")
    if A.nnz and not np.all(np.isfinite(A.data)):
        raise ValueError(f"{name} must be finite (it contains NaN or inf)")
    return A


def _directions(directions) -> tuple:
    out = []
    for d in directions:
        d = DIRECTIONS.get(d, d) if isinstance(d, str) else d
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 1 <= int(d) <= 6:
            raise ValueError(f"direction {d!r} is not allowed; allowed 1-6 or "
                             f"{sorted(DIRECTIONS, key=DIRECTIONS.get)}")
        out.append(int(d))
    return tuple(out)


@dataclass
class FEModel:
    """Sparse M, K, optional C of an FE model with its DOF table and named node sets."""

    K: object
    M: object
    dofs: np.ndarray
    """(n, 2) int: (node id, direction 1-6) of every global DOF."""
    C: object = None
    node_sets: Mapping[str, Sequence[int]] = field(default_factory=dict)
    """Named sets of node ids (e.g. "contact", "left", "right", "force", "response")."""
    nodes: np.ndarray | None = None
    """(nnodes,) node ids of ``coords``."""
    coords: np.ndarray | None = None
    """(nnodes, 3) node coordinates, m."""
    name: str = "fe_model"
    meta: dict = field(default_factory=dict)
    """Where the model came from (format, file, units, ...)."""

    def __post_init__(self):
        self.K = _square("K", self.K)
        n = self.K.shape[0]
        self.M = _square("M", self.M, n)
        self.C = _square("C", self.C, n)
        d = np.asarray(self.dofs)
        if d.shape != (n, 2) or not np.issubdtype(d.dtype, np.integer):
            raise ValueError(f"dofs must be an ({n}, 2) integer array of (node id, direction), "
                             f"got shape {d.shape} and dtype {d.dtype}")
        if d.size and (d[:, 1].min() < 1 or d[:, 1].max() > 6):
            raise ValueError("dofs directions must be in 1..6 (x, y, z, rx, ry, rz)")
        self.dofs = d.astype(np.int64)
        key = self.dofs[:, 0] * 8 + self.dofs[:, 1]
        if np.unique(key).size != n:
            raise ValueError("dofs has repeated (node id, direction) rows")
        self._index = {int(k): i for i, k in enumerate(key)}
        self.node_sets = {str(k): np.asarray(v, dtype=np.int64).ravel()
                          for k, v in dict(self.node_sets).items()}
        known = set(self.dofs[:, 0].tolist())
        for k, v in self.node_sets.items():
            missing = sorted(set(v.tolist()) - known)
            if missing:
                raise ValueError(f"node_sets[{k!r}] has nodes with no DOF in the model: "
                                 f"{missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if (self.nodes is None) != (self.coords is None):
            raise ValueError("nodes and coords go together: give both or neither")
        if self.nodes is not None:
            self.nodes = np.asarray(self.nodes, dtype=np.int64).ravel()
            self.coords = np.asarray(self.coords, dtype=float)
            if self.coords.shape != (self.nodes.size, 3):
                raise ValueError(f"coords must be ({self.nodes.size}, 3) like nodes, got "
                                 f"{self.coords.shape}")

    @property
    def ndof(self) -> int:
        return self.K.shape[0]

    def node_set(self, name: str) -> np.ndarray:
        """The node ids of the set ``name`` (a ValueError naming the sets there are)."""
        if name not in self.node_sets:
            raise ValueError(f"node set {name!r} is not in the model; it has "
                             f"{sorted(self.node_sets)}")
        return self.node_sets[name]

    def dof_index(self, nodes, directions=(1, 2, 3)) -> np.ndarray:
        """Global DOF indices of ``nodes`` (ids, or a node-set name), ``(len(nodes),
        len(directions))``: row i holds node i's DOFs in the order of ``directions``."""
        if isinstance(nodes, str):
            nodes = self.node_set(nodes)
        dirs = _directions(directions)
        nodes = np.asarray(nodes, dtype=np.int64).ravel()
        out = np.empty((nodes.size, len(dirs)), dtype=np.int64)
        for i, nd in enumerate(nodes.tolist()):
            for j, d in enumerate(dirs):
                k = self._index.get(nd * 8 + d)
                if k is None:
                    raise ValueError(f"node {nd} has no DOF in direction {d} in the model")
                out[i, j] = k
        return out

    def node_coords(self, nodes) -> np.ndarray:
        """(len(nodes), 3) coordinates of ``nodes`` (ids, or a node-set name)."""
        if self.coords is None:
            raise ValueError("the model has no node coordinates (nodes/coords)")
        if isinstance(nodes, str):
            nodes = self.node_set(nodes)
        pos = {int(k): i for i, k in enumerate(self.nodes.tolist())}
        nodes = np.asarray(nodes, dtype=np.int64).ravel()
        try:
            return self.coords[[pos[int(k)] for k in nodes]]
        except KeyError as e:
            raise ValueError(f"node {e.args[0]} has no coordinates in the model") from None
