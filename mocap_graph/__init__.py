"""mocap_graph: multi-joint movement, skeletal parameters and marker attachments from motion
capture, with calibrated uncertainty (after Todorov 2007), on a GTSAM factor graph.

Pipeline: model -> kinematics -> residuals -> priors -> estimators (filters, graph smoother,
incremental) -> observability -> results; on top of it, :func:`mocap_graph.fit.fit` (a lab's
files to results) and :func:`run_study` (many subjects, on Dask). The original toolbox's functions are in
:mod:`mocap_graph.compat`.
"""

from . import _jit as _jit  # first: it tells numba where our kernels are cached (mocap_graph/_jit.py)
from ._jit import compile_kernels as compile_kernels
from .errors import DataNotFoundError as DataNotFoundError
from .errors import DataShapeError as DataShapeError
from .errors import FileFormatError as FileFormatError
from .errors import MissingExtraError as MissingExtraError
from .errors import MocapGraphError as MocapGraphError
from .errors import MocapGraphWarning as MocapGraphWarning
from .errors import ModelError as ModelError
from .errors import OptionError as OptionError
from .errors import OsimFormatError as OsimFormatError
from .filters import FilterConfig as FilterConfig
from .fit import FitResult as FitResult
from .fit import load_model as load_model
from .filters import extended_kalman_filter as extended_kalman_filter
from .filters import gauss_newton_filter as gauss_newton_filter
from .graph import GraphProblem as GraphProblem
from .graph import IncrementalConfig as IncrementalConfig
from .graph import IncrementalResult as IncrementalResult
from .graph import IncrementalSolver as IncrementalSolver
from .graph import RobustLoss as RobustLoss
from .graph import SmootherConfig as SmootherConfig
from .graph import SmootherResult as SmootherResult
from .graph import estimate_incremental as estimate_incremental
from .graph import smooth as smooth
from .graph import smooth_trials as smooth_trials
from .kinematics import Pose as Pose
from .kinematics import forward_kinematics as forward_kinematics
from .model import Category as Category
from .model import JointType as JointType
from .model import KinematicModel as KinematicModel
from .model import Segment as Segment
from .model import SensorType as SensorType
from .modelfile import ModelBuilder as ModelBuilder
from .modelfile import ModelFile as ModelFile
from .modelfile import load_model_file as load_model_file
from .modelfile import write_model_file as write_model_file
from .noise import NoiseEstimate as NoiseEstimate
from .noise import estimate_noise as estimate_noise
from .observability import CalibrationPosture as CalibrationPosture
from .observability import ExtraMarker as ExtraMarker
from .observability import ExtraOrientationSensor as ExtraOrientationSensor
from .observability import Goniometer as Goniometer
from .observability import IdentifiabilityReport as IdentifiabilityReport
from .observability import ObservabilityReport as ObservabilityReport
from .observability import identifiability as identifiability
from .observability import observability as observability
from .observability import rank_candidates as rank_candidates
from .observability import recording_identifiability as recording_identifiability
from .priors import Priors as Priors
from .priors import compressed_priors as compressed_priors
from .residuals import ResidualEvaluation as ResidualEvaluation
from .residuals import evaluate_residuals as evaluate_residuals
from .results import Estimate as Estimate
from .study import read_manifest as read_manifest
from .study import run_study as run_study
from .simulate import HandSetup as HandSetup
from .simulate import Simulation as Simulation
from .simulate import five_finger_hand as five_finger_hand
from .simulate import simulate as simulate
from .simulate import simulate_five_finger_hand as simulate_five_finger_hand
from .simulate import simulate_three_link as simulate_three_link
from .simulate import three_link_arm as three_link_arm

__version__ = "0.1.0"

from ._jit import check_kernel_cache as _check_kernel_cache  # noqa: E402

_check_kernel_cache()  # stale cached kernels are removed before use; old folders pruned
del _check_kernel_cache
