"""Readers for motion-capture files and the OpenSim model importer.

- :func:`read_trc` (OpenSim TRC markers) and :func:`read_c3d` (C3D via the optional ``ezc3d``)
  return :class:`MarkerData` (``Y`` (T, 3M) marker-major, NaN for gaps);
- :func:`read_mot` reads OpenSim ``.mot``/``.sto`` coordinates (:class:`Coordinates`);
- :func:`import_osim` turns an ``.osim`` model into our :class:`~mocap_graph.model.KinematicModel`
  with the coordinate mapping and marker order (:class:`OsimImport`);
- :func:`read_tsv` (Qualisys TSV) and :func:`read_csv_markers` (plain CSV) return :class:`MarkerData`;
  :func:`read_sto_quaternions` reads OpenSense orientation tables (:class:`OrientationData`);
- :func:`read_markers` picks the marker reader by extension (``.trc``, ``.c3d``, ``.tsv``, ``.csv``);
- :func:`write_mot`, :func:`write_sto`, :func:`write_trc`, :func:`write_csv`, :func:`write_json`,
  :func:`write_npz` write results (:mod:`mocap_graph.io.writers`);
- :func:`export_osim` writes a calibrated model back into its ``.osim`` template
  (:mod:`mocap_graph.io.osim_export`);
- :func:`write_biomod` writes a KinematicModel as a biorbd ``.bioMod`` text model (atomically,
  through :func:`mocap_graph.io._atomic.atomic_write`, as every writer should).

Hostile input: every reader ends with a result or a :mod:`mocap_graph.errors` exception
(:class:`FileFormatError` / :class:`OsimFormatError` naming the file and the line, byte or
parameter; :class:`~mocap_graph.errors.DataNotFoundError` for a missing path), warns with
:class:`~mocap_graph.errors.MocapGraphWarning` where the input is usable but suspect (a TRC's
``NumFrames`` or a MOT's ``nRows`` that disagrees with the rows, a C3D cut short, latin-1
text), and never lets ezc3d crash the interpreter (see :mod:`mocap_graph.io.c3d`).
``FileFormatError`` and ``OsimFormatError`` live in :mod:`mocap_graph.errors`; the names here
are aliases kept for old imports.
"""

from .biomod import BiomodExport as BiomodExport
from .biomod import write_biomod as write_biomod
from .c3d import read_c3d as read_c3d
from .csv_markers import read_csv_markers as read_csv_markers
from .markers import read_markers as read_markers
from .mot import Coordinates as Coordinates
from .mot import read_mot as read_mot
from .opensim import CoordinateMapping as CoordinateMapping
from .opensim import OsimFormatError as OsimFormatError
from .opensim import OsimImport as OsimImport
from .opensim import import_osim as import_osim
from .osim_export import OsimExport as OsimExport
from .osim_export import export_osim as export_osim
from .sto import OrientationData as OrientationData
from .sto import read_sto_quaternions as read_sto_quaternions
from .trc import FileFormatError as FileFormatError
from .trc import MarkerData as MarkerData
from .trc import read_trc as read_trc
from .tsv import read_tsv as read_tsv
from .writers import write_csv as write_csv
from .writers import write_json as write_json
from .writers import write_mot as write_mot
from .writers import write_npz as write_npz
from .writers import write_sto as write_sto
from .writers import write_trc as write_trc

__all__ = [
           "BiomodExport",
           "CoordinateMapping",
           "Coordinates",
           "FileFormatError",
           "MarkerData",
           "OsimFormatError",
           "OrientationData",
           "OsimImport",
           "OsimExport",
           "export_osim",
           "import_osim",
           "read_c3d",
           "read_csv_markers",
           "read_markers",
           "read_mot",
           "read_sto_quaternions",
           "read_trc",
           "read_tsv",
           "write_biomod",
           "write_csv",
           "write_json",
           "write_mot",
           "write_npz",
           "write_sto",
           "write_trc",
]
