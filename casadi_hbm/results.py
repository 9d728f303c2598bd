"""Branch results: arrays of a traced frequency response, records, status, save/load/CSV."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

STATUSES = ("completed", "max_points", "step_too_small", "left_range", "start_failed", "failed",
            "interrupted")
"""``completed`` is the only status whose branch covers the whole requested range;
``interrupted``: stopped by Ctrl-C (or SIGTERM under the CLI), the points traced so far."""


@dataclass
class Branch:
    """A traced solution branch (one row per accepted point)."""

    omega: np.ndarray
    """Excitation frequency per point, rad/s."""
    X: np.ndarray
    """(npoints, nx) harmonic coefficients (DOF-major layout)."""
    s: np.ndarray
    """Arc length (scaled units) at each point."""
    ds: np.ndarray
    """Step size that led to each point (0 for the first)."""
    newton_iterations: np.ndarray
    residual_norm: np.ndarray
    """||R||_2 / ||Fe||_2 at each point."""
    status: str
    message: str
    f_range: tuple = (np.nan, np.nan)
    """Requested frequency range (Hz)."""
    records: dict = field(default_factory=dict)
    """name -> array with one leading row per point."""
    meta: dict = field(default_factory=dict)
    wall_s: float = float("nan")
    tracer: object = field(default=None, repr=False, compare=False)
    """The continuation object that traced it (gives ``peak`` its refinement); not saved."""
    Z: np.ndarray | None = None
    """(npoints, nz) contact coordinates, the unknowns of a condensed trace (else None)."""

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status = {self.status!r} is not allowed; allowed {STATUSES}")

    @property
    def converged(self) -> bool:
        """True only if the whole requested frequency range was traced."""
        return self.status == "completed"

    @property
    def freq_hz(self) -> np.ndarray:
        return self.omega / (2 * np.pi)

    @property
    def unknowns(self) -> np.ndarray:
        """The continuation's unknowns per point: Z if condensed, else X."""
        return self.X if self.Z is None else self.Z

    @property
    def n_points(self) -> int:
        return int(self.omega.size)

    def __len__(self):
        return self.n_points

    def peak(self, record: str = "tip_amp", refine: bool = True):
        """Maximum of a scalar record along the branch: ``(value, freq_hz, X, omega)``.

        With ``refine`` (and the tracer attached) the maximum is located between points by a
        bounded 1-D search along the branch, each trial point a corrected solution; otherwise
        the best point is returned."""
        vals = np.asarray(self.records[record])
        if vals.ndim != 1:
            raise ValueError(f"record {record!r} is not scalar per point")
        if vals.size == 0:
            raise ValueError("the branch has no points")
        k = int(np.nanargmax(vals))
        if refine and self.tracer is not None and 0 < k < vals.size - 1:
            return self.tracer.refine_peak(self, record, k)
        return float(vals[k]), float(self.freq_hz[k]), self.X[k].copy(), float(self.omega[k])

    # -- persistence --------------------------------------------------------------------------
    def save(self, path):
        """Save to ``.npz`` (arrays, records, status, message, meta)."""
        arrays = {f"rec__{k}": np.asarray(v) for k, v in self.records.items()}
        if self.Z is not None:
            arrays["Z"] = self.Z
        head = {"format": "casadi_hbm.Branch", "version": 1, "status": self.status,
                "message": self.message, "f_range": list(map(float, self.f_range)),
                "meta": self.meta, "wall_s": self.wall_s}
        with open(path, "wb") as fh:      # a file object: numpy must not append ".npz"
            np.savez_compressed(fh, omega=self.omega, X=self.X, s=self.s, ds=self.ds,
                                newton_iterations=self.newton_iterations,
                                residual_norm=self.residual_norm,
                                header=np.array(json.dumps(head)), **arrays)

    @classmethod
    def load(cls, path) -> "Branch":
        try:
            with np.load(path, allow_pickle=False) as z:
                head = json.loads(str(z["header"]))
                if head.get("format") != "casadi_hbm.Branch":
                    raise ValueError("not a casadi_hbm branch file")
                recs = {k[5:]: z[k] for k in z.files if k.startswith("rec__")}
                return cls(omega=z["omega"], X=z["X"], s=z["s"], ds=z["ds"],
                           newton_iterations=z["newton_iterations"],
                           residual_norm=z["residual_norm"], status=head["status"],
                           message=head["message"], f_range=tuple(head["f_range"]),
                           records=recs, meta=head.get("meta", {}),
                           wall_s=head.get("wall_s", float("nan")),
                           Z=z["Z"] if "Z" in z.files else None)
        except (OSError, KeyError, ValueError, json.JSONDecodeError, EOFError) as e:
            raise ValueError(f"cannot load branch from {path!s}: {e}") from None

    def to_csv(self, path):
        """One row per point: frequency, arc length, step, Newton iterations, residual,
        scalar records, and per-point vector records flattened (``name[i]``)."""
        cols = {"freq_hz": self.freq_hz, "omega_rad_s": self.omega, "s": self.s, "ds": self.ds,
                "newton_iterations": self.newton_iterations, "residual_norm": self.residual_norm}
        for k, v in self.records.items():
            v = np.asarray(v)
            if v.ndim == 1:
                cols[k] = v
            elif v.ndim == 2 and v.shape[1] <= 64:
                for i in range(v.shape[1]):
                    cols[f"{k}[{i}]"] = v[:, i]
        names = list(cols)
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names]) if names else []
        header = f"status={self.status}; {self.message}\n" + ",".join(names)
        np.savetxt(path, data, delimiter=",", header=header, comments="# ", fmt="%.10g")
