"""mocaplab: motion-capture acquisition, tracker simulation and batch joint kinematics.

One import root with three layers: ``mocaplab.processing`` (the batch kinematics, pure numpy),
``mocaplab.acquisition`` (the tracker driver and the live chain) and ``mocaplab.simulators`` (a
software tracker). ``mocaplab.common`` holds what they all share; ``mocaplab.chain`` and
``mocaplab.demo`` sit above them, and ``python -m mocaplab`` is the command dispatcher.
"""

from .common import __version__

__all__ = ["__version__"]
