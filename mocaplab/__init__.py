"""mocaplab: motion-capture acquisition, tracker simulation and batch joint kinematics.

One import root with three layers: ``mocaplab.processing`` (the batch kinematics, pure numpy),
``mocaplab.acquisition`` (the tracker driver and the live chain) and ``mocaplab.simulators`` (a
software tracker). ``mocaplab.shared`` holds what they all share (one module a meaning);
``mocaplab.chain`` and ``mocaplab.demo`` sit above them, and ``python -m mocaplab`` is the
command dispatcher.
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

from mocaplab.shared.version import __version__  # noqa: E402

__all__ = ["__version__"]
