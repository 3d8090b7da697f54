"""The process-wide option of the compiler behind :mod:`.kernels`, set by an explicit call from
the commands that run the kernels (``batch``, ``sample``, ``export``, ``record``, ``monitor``,
``acquire``, ``simulate``, ``demo``), from a cluster worker's task, and by a script that wants
their speed (:func:`mocaplab.configure_compiler`); importing mocaplab changes no process state.

LLVM vectorises a loop over frames only if it can check, on entering it, that the rows it writes
do not overlap those it reads, and gives up past 128 such checks. A segment's Newton-Euler
(``kernels.leg_kinetics``) writes 13 rows and reads 30: 390 checks, a few hundred comparisons a
call, for a loop three times as fast. Vectorising reorders no arithmetic (without fast-math a
loop's results are the same to the last bit), so the option changes how fast the kernels run,
never what they compute. It must be set before a kernel is first compiled in the process (the
compiled code is cached beside the package and used as it was compiled).
"""

from __future__ import annotations

VECTORISE_CHECKS = 1024
_configured = False


def configure_compiler() -> bool:
    """Raise LLVM's limit on a vectorised loop's overlap checks to :data:`VECTORISE_CHECKS`, once
    a process (later calls do nothing).

    Returns
    -------
    bool
        True: the option is set.
    """
    global _configured
    if not _configured:
        import llvmlite.binding as llvm

        llvm.set_option("", f"-vectorize-memory-check-threshold={VECTORISE_CHECKS}")
        _configured = True
    return _configured
