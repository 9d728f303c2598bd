"""Finite-element models (issue 17; docs/fe.md): the model container, file import and export,
the cyclic sector, the tuned FE disk on one sector for the HBM, the mistuned disk of reduced
sectors, and a parametric gmsh + scikit-fem blade-disk sector.  The optional libraries (the ``fe``, ``nastran`` and ``ansys``
extras) are imported only when a function needs them."""
from .blade import blade_sector, bonded, tie_stiffness
from .cyclic import CyclicSector, rotation
from .io import load_fe_model, save_fe_model
from .model import DIRECTIONS, FEModel
from .reduction import CBReduction, TruncationCheck, craig_bampton, truncation_check
from .mistuned import MistunedDisk
from .sector import FESector

__all__ = ["DIRECTIONS", "FEModel", "load_fe_model", "save_fe_model", "CyclicSector", "rotation",
           "FESector", "MistunedDisk", "blade_sector", "bonded", "tie_stiffness", "craig_bampton",
           "CBReduction", "truncation_check", "TruncationCheck"]
