"""Observability and identifiability of a kinematic model's parameters.

- :mod:`.check`: the original toolbox's three structural tests (estimation, one-sample and full
  system identification), exact, with every null-space direction named (DESIGN §6);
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
