"""How the kernels are compiled: numba's ``njit``, cached beside the source, with each kernel's
compile shared by the processes that start together.

On a cold cache (a fresh install, a changed kernel) every process that calls a kernel compiles
it: a batch's two workers compiled each kernel twice, a test suite's four workers four times,
tens of seconds of a core each. A :func:`kernel` takes, before it compiles a signature, a lock of
its own (a file beside its cache, ``<kernel>.nbi.lock``), and numba looks in the cache again once
it has it: the first process compiles and saves, the others wait and load what it saved.

Nothing process-wide changes: each kernel's dispatcher gets its own ``compile``. The lock is
taken inside numba's compiler lock, so in one process one thread at most waits for it; a kernel
compiled inside another's compile takes its lock after its caller's, in the order of the calls,
so two processes never wait for each other. A process that dies holding a lock releases it. A
signature already compiled, or a cache folder that cannot be written, is compiled as numba
does it.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Callable

from numba import njit
from numba.core import sigutils
from numba.core.compiler_lock import global_compiler_lock


def kernel(**options) -> Callable:
    """``numba.njit(cache=True, **options)``, its compiles shared across processes."""
    def decorate(func):
        return _compiled_once(njit(cache=True, **options)(func))

    return decorate


def _compiled_once(dispatcher):
    numba_compile = dispatcher.compile
    cache = dispatcher._cache
    index = getattr(getattr(cache, "_cache_file", None), "_index_name", None)
    folder = getattr(cache, "cache_path", None)
    if index is None or folder is None:            # no cache: nothing to share
        return dispatcher

    def compile(sig):
        args, _ = sigutils.normalize_signature(sig)
        if tuple(args) in dispatcher.overloads:
            return numba_compile(sig)
        with global_compiler_lock:
            try:
                os.makedirs(folder, exist_ok=True)
                fd = os.open(os.path.join(folder, index + ".lock"), os.O_RDWR | os.O_CREAT,
                             0o644)
            except OSError:
                return numba_compile(sig)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                return numba_compile(sig)
            finally:
                os.close(fd)                       # the lock goes with it

    dispatcher.compile = compile
    return dispatcher
