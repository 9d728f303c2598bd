"""Former name of :mod:`casadi_hbm.paper`, the paper's studies (Figs. 2-4): ``import
casadi_hbm.studies`` gives that very module, so existing imports keep working.  New code imports
:mod:`casadi_hbm.paper` (the parameter studies are :mod:`casadi_hbm.study`)."""
import sys

from . import paper

sys.modules[__name__] = paper
