"""mocaplab: motion-capture acquisition, tracker simulation and batch joint kinematics.

One import root with three layers: ``mocaplab.processing`` (the batch kinematics, pure numpy),
``mocaplab.acquisition`` (the tracker driver and the live chain) and ``mocaplab.simulators`` (a
software tracker). ``mocaplab.shared`` holds what they all share (one module a meaning);
``mocaplab.chain`` and ``mocaplab.demo`` sit above them, and ``python -m mocaplab`` is the
command dispatcher.

The names below are the library's front door for a scientist's own script or notebook
(docs/python.md); each is loaded on first use, so ``import mocaplab`` costs nothing the
command line does not need.
"""

from pathlib import Path as _Path

# A source checkout run in place (``python -m mocaplab`` from the repository root puts the root on
# sys.path, so this folder is found before any installed copy): the layer folders sit beside this
# one there, not inside it, so they are added to the package's search path. An installed package
# holds its layers inside and is left as it is.
_here = _Path(__file__).resolve().parent
if not (_here / "processing").is_dir() and (_here.parent / "pyproject.toml").is_file() \
        and (_here.parent / "processing" / "__init__.py").is_file():
    __path__.append(str(_here.parent))  # noqa: F821 - a package's own __path__

from typing import TYPE_CHECKING  # noqa: E402

from mocaplab.shared.version import __version__  # noqa: E402

# public name -> the module that holds it (the one statement of the curated API)
_PUBLIC = {
    "MocapError": "mocaplab.shared.errors",
    "ConfigError": "mocaplab.shared.errors",
    "DataFileError": "mocaplab.shared.errors",
    "LabConfig": "mocaplab.processing.config",
    "default_config": "mocaplab.processing.config",
    "load_config": "mocaplab.processing.config",
    "SubjectRecord": "mocaplab.processing.records",
    "Trial": "mocaplab.processing.records",
    "make_subject": "mocaplab.processing.synthetic",
    "read_subject_workbook": "mocaplab.processing.formats.workbook",
    "read_c3d": "mocaplab.processing.formats.c3d",
    "read_c3d_subject": "mocaplab.processing.formats.c3d",
    "write_c3d": "mocaplab.processing.formats.c3d",
    "process_subject": "mocaplab.processing.analysis.pipeline",
    "SubjectResult": "mocaplab.processing.analysis.pipeline",
    "TrialResult": "mocaplab.processing.analysis.pipeline",
    "rotation_from_angles": "mocaplab.processing.numerics.angles",
    "derivatives": "mocaplab.processing.numerics.signal",
    "lowpass": "mocaplab.processing.numerics.signal",
    "run_batch": "mocaplab.processing.batch.runner",
    "configure_compiler": "mocaplab.shared.processes",
}

__all__ = ["__version__", *_PUBLIC]

if TYPE_CHECKING:                      # what a type checker and an editor see of the names
    from mocaplab.processing.analysis.pipeline import SubjectResult, TrialResult, process_subject
    from mocaplab.processing.batch.runner import run_batch
    from mocaplab.processing.config import LabConfig, default_config, load_config
    from mocaplab.processing.formats.c3d import read_c3d, read_c3d_subject, write_c3d
    from mocaplab.processing.formats.workbook import read_subject_workbook
    from mocaplab.processing.numerics.angles import rotation_from_angles
    from mocaplab.processing.numerics.signal import derivatives, lowpass
    from mocaplab.processing.records import SubjectRecord, Trial
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.shared.errors import ConfigError, DataFileError, MocapError
    from mocaplab.shared.processes import configure_compiler


def __getattr__(name: str):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'mocaplab' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value                # found once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
