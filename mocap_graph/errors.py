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


class FileFormatError(MocapGraphError, ValueError):
    """A file does not follow its format (TRC, MOT, C3D, bioMod...).

    ``FileFormatError(path, line, message)`` reads ``"{path}, line {line}: {message}"``; with
    ``line=None`` and ``at="byte 1018"`` (or ``"parameter POINT:USED"``, ``"element <Marker>"``)
    it reads ``"{path}, byte 1018: {message}"``; with neither, ``"{path}: {message}"``. The
    parts stay available as ``path``, ``line``, ``at`` and ``detail``. The one-argument form
    ``FileFormatError("complete message")`` is kept for old callers.
    """

    def __init__(self, path: object, line: int | None = None, message: str | None = None, *,
                 at: str | None = None) -> None:
        if message is None and line is None and at is None:  # legacy: a complete message
            self.path, self.detail = None, str(path)
        else:
            self.path, self.detail = str(path), "" if message is None else str(message)
        self.line, self.at = line, at
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.path is None:
            return self.detail
        where = f", line {self.line}" if self.line is not None else f", {self.at}" if self.at else ""
        return f"{self.path}{where}: {self.detail}"

    def __reduce__(self):  # picklable across processes (the C3D reader's isolated child)
        if self.path is None:
            return (type(self), (self.detail,))
        return (_rebuild_file_error, (type(self), self.path, self.line, self.detail, self.at))


def _rebuild_file_error(cls, path, line, message, at):
    return cls(path, line, message, at=at)


class OsimFormatError(FileFormatError):
    """An ``.osim`` model (or marker-set XML) the importer cannot read; names file, element, line."""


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
