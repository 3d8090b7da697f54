"""mocaplab: motion-capture acquisition, tracker simulation and batch joint kinematics.

The distribution holds three layers (``processing``, ``acquisition``, ``simulators``); this small
package only carries the version and the ``mocaplab`` command dispatcher.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("mocaplab")
except _metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
