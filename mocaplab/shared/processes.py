"""Process handling: SIGTERM as an interrupt, signals that stop a loop, a child that dies with its
parent, the memory and garbage-collector settings of long-running processes, and the compiler
option of the kernels (:func:`configure_compiler`). Each setting is made by an explicit call;
importing mocaplab changes no process state."""

from __future__ import annotations

import gc
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class Terminated(KeyboardInterrupt):
    """SIGTERM inside :func:`sigterm_interrupts`: unwinds like Ctrl-C, so the same clean-up runs
    (child processes killed, scratch folders removed)."""


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While the block runs (in the main thread), SIGTERM raises :class:`Terminated`."""
    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """While the block runs, SIGINT and SIGTERM wait; when it ends, the first one that came is
    delivered under the handlers that were there before. For a step that makes something the
    caller must clean up (a Dask client, which a signal in its constructor would leave half made
    and unnamed), so the step either does not begin or is done and held."""
    got: list[int] = []
    previous = {sig: signal.signal(sig, lambda n, _frame: got.append(n))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if got:
            signal.raise_signal(got[0])


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT and SIGTERM set while the block runs (handlers restored after)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def die_with_parent(sig: int) -> bool:
    """On Linux, have this process get ``sig`` when the one that started it dies, even by SIGKILL
    (``PR_SET_PDEATHSIG``); whether that could be set. For a child, before or after exec."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, sig)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False
    return True


MMAP_THRESHOLD = 32 << 20    # glibc's largest: blocks up to this come from the heap, not mmap
TRIM_THRESHOLD = 256 << 20   # freed heap is kept up to this, not handed back at once


def keep_freed_memory() -> bool:
    """For a batch process, once: have glibc keep the memory it frees for the next allocation
    instead of returning each block of over 128 kB to the system (``mallopt``); whether that
    could be set. A trial's arrays are allocated and freed again for every trial, and on a
    virtual machine each page of a block fresh from the system costs a fault of microseconds
    when first written (docs/kinetics.md, "Speed": half of a 1,000-frame trial's kinetics).
    The process keeps its peak size instead of shrinking between trials."""
    global _freed_kept
    if _freed_kept is None:
        _freed_kept = False
        if sys.platform.startswith("linux"):
            import ctypes

            try:
                libc = ctypes.CDLL(None)
                _freed_kept = bool(libc.mallopt(-3, MMAP_THRESHOLD)      # M_MMAP_THRESHOLD
                                   and libc.mallopt(-1, TRIM_THRESHOLD))  # M_TRIM_THRESHOLD
            except (OSError, AttributeError):     # not glibc
                pass
    return _freed_kept


_freed_kept: bool | None = None


SWITCH_INTERVAL_S = 0.0005   # a live process's threads hand the GIL on within this (5 ms default)


def settle_gc() -> None:
    """For a long-running live process, once it is set up: what start-up built is frozen out of
    the garbage collector, and full collections (a pass over every object, such as a daemon's
    thousands of recent frames) come a hundred times less often. Frames, bus messages and
    angles make no reference cycles, so nothing piles up; the stream loses its GC stalls."""
    gc.collect()
    gc.freeze()
    first, second, _ = gc.get_threshold()
    gc.set_threshold(first, second, 1000)
    sys.setswitchinterval(SWITCH_INTERVAL_S)


VECTORISE_CHECKS = 1024      # LLVM's limit on a vectorised loop's overlap checks (128 by default)
_compiler_configured = False


def configure_compiler() -> bool:
    """Let the compiled kernels' loops vectorise: LLVM's limit on the overlap checks a loop may
    need before it is vectorised, raised to :data:`VECTORISE_CHECKS`, once a process.

    LLVM vectorises a loop over frames only if it can check, on entering it, that the rows it
    writes do not overlap those it reads, and gives up past 128 such checks; a segment's
    Newton-Euler (``kernels.leg_kinetics``) needs 390, for a loop three times as fast.
    Vectorising reorders no arithmetic (no fast-math), so the option changes how fast the
    kernels run, never what they compute. It takes effect only if made before numba sets up
    its compiler, which it does when the kernels are first imported: the ``mocaplab`` command
    makes it before it loads any command, a Dask worker started by the batch at start-up
    (``--preload``), a script before its first other use of mocaplab.

    Returns
    -------
    bool
        True: the option is set.
    """
    global _compiler_configured
    if not _compiler_configured:
        import llvmlite.binding as llvm

        llvm.set_option("", f"-vectorize-memory-check-threshold={VECTORISE_CHECKS}")
        _compiler_configured = True
    return _compiler_configured


def dask_setup(worker: object = None) -> None:
    """A Dask worker's preload hook (``dask worker --preload mocaplab.shared.processes``):
    the compiler option, before the worker's first task imports the kernels."""
    configure_compiler()
