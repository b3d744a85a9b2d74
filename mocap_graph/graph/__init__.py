"""The factor-graph estimators on GTSAM: batch smoother with marginals, incremental solver."""

from .factors import GraphProblem as GraphProblem
from .factors import RobustLoss as RobustLoss
from .factors import build_nonlinear_graph as build_nonlinear_graph
from .incremental import IncrementalConfig as IncrementalConfig
from .incremental import IncrementalResult as IncrementalResult
from .incremental import IncrementalSolver as IncrementalSolver
from .incremental import estimate_incremental as estimate_incremental
from .smoother import IterationRecord as IterationRecord
from .smoother import SmootherConfig as SmootherConfig
from .smoother import SmootherResult as SmootherResult
from .smoother import smooth as smooth
from .smoother import smooth_trials as smooth_trials
