"""Exception types a user can catch.

Every error names the object (row, field, sensor), the expected and the actual value, so the
message alone says what to fix. Internal invariants use ``assert`` instead.
"""

from __future__ import annotations


class MocapGraphError(Exception):
    """Base class of every error raised by mocap_graph."""


class ModelError(MocapGraphError, ValueError):
    """The kinematic model (segment matrix or named description) is malformed."""


class DataShapeError(MocapGraphError, ValueError):
    """Measurements, states or covariances do not have the shape the model expects."""


class OptionError(MocapGraphError, ValueError):
    """An option or configuration value is out of range."""


class DataNotFoundError(MocapGraphError, FileNotFoundError):
    """A data file (recording, reference output) is not where it was looked for."""


class MocapGraphWarning(UserWarning):
    """An estimator or reader is not sure of its answer: not converged, a start that diverged, a
    fit far worse than the noise model, samples down-weighted as outliers, input that was
    repaired. The result carries the same information in its fields (``converged``,
    ``warnings``, ``outliers``...), so code can check them without catching warnings."""


class MissingExtraError(MocapGraphError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


def require_extra(module: str, extra: str):
    """Import ``module`` or raise :class:`MissingExtraError` naming ``pip install mocap_graph[extra]``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError(
            f"{module!r} is needed for this feature but is not installed; "
            f"install it with: pip install 'mocap_graph[{extra}]'"
        ) from exc
