"""Observability and identifiability of a kinematic model's parameters.

- :mod:`.check`: the original toolbox's three structural tests (estimation, one-sample and full
  system identification), exact, with every null-space direction named
  (docs/observability.md);
- :mod:`.identifiability`: what a recording actually determines: prior against posterior
  standard deviations of the constants and the weakest directions of their information;
- :mod:`.design`: ranking candidate extra sensors and calibration postures by how much they
  would shrink the constants' posterior uncertainty.
"""

from .check import NullDirection as NullDirection
from .check import ObservabilityConfig as ObservabilityConfig
from .check import ObservabilityReport as ObservabilityReport
from .check import TestResult as TestResult
from .check import check as check
from .check import noise_free_jacobians as noise_free_jacobians
from .check import observability as observability
from .check import sample_configurations as sample_configurations
from .design import CalibrationPosture as CalibrationPosture
from .design import CandidateRanking as CandidateRanking
from .design import CandidateScore as CandidateScore
from .design import ExtraMarker as ExtraMarker
from .design import ExtraOrientationSensor as ExtraOrientationSensor
from .design import Goniometer as Goniometer
from .design import rank_candidates as rank_candidates
from .identifiability import METHOD_INDEPENDENT_FRAMES as METHOD_INDEPENDENT_FRAMES
from .identifiability import METHOD_SMOOTHER as METHOD_SMOOTHER
from .identifiability import IdentifiabilityReport as IdentifiabilityReport
from .identifiability import WeakDirection as WeakDirection
from .identifiability import constants_prior_covariance as constants_prior_covariance
from .identifiability import filter_linearisation as filter_linearisation
from .identifiability import frames_information as frames_information
from .identifiability import identifiability as identifiability
from .identifiability import recording_identifiability as recording_identifiability
