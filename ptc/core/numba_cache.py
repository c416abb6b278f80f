"""Loading a numba kernel's specialization from numba's on-disk cache without numba's generic set-up.

numba's own cache load (``Dispatcher.compile`` → ``Cache.load_overload``) first refreshes the target context:
it imports every typing and lowering registry numba has (numpy's linear algebra, which imports
``scipy.linalg``, random generators, typed containers …) and installs them in the typing context. A process
pays that once, ~0.25 s of CPU holding the GIL, although a cached specialization is compiled object code that
none of it is needed for: only numba's runtime (NRT: the allocator the kernels' ``np.zeros`` use) is.
:func:`call_cached` loads a cached specialization the way ``Dispatcher.compile`` does on a cache hit, with the
runtime initialized and the registries left alone; a compilation (a cache miss, a changed source) takes
numba's own path, which refreshes the contexts itself (``CompilerBase``). Importing this module does not
import numba.
"""

from __future__ import annotations


def call_cached(kernel, *args):
    """``kernel(*args)`` for a numba dispatcher ``kernel``, its specialization for the types of ``args`` loaded
    first from numba's on-disk cache when it is there (:func:`load_cached`); returns what the kernel returns."""
    load_cached(kernel, args)
    return kernel(*args)


def load_cached(kernel, args: tuple) -> bool:
    """Load the specialization of the numba dispatcher ``kernel`` for the types of ``args`` from numba's cache,
    as ``Dispatcher.compile`` loads a cache hit but without refreshing the target context (the registries);
    whether the kernel has that specialization now. False on a cache miss or any failure (numba's own path
    then loads or compiles it at the call, with its full set-up)."""
    try:
        from numba.core.compiler_lock import global_compiler_lock
        from numba.core.runtime.nrt import rtsys
        from numba.core.typing.typeof import Purpose, typeof

        signature = tuple(typeof(value, Purpose.argument) for value in args)
        with global_compiler_lock:
            if signature in kernel.overloads:
                return True
            if not kernel._can_compile:
                return False  # compilation disabled: numba's own path would not load it either
            rtsys.initialize(kernel.targetctx)
            result = kernel._cache._load_overload(signature, kernel.targetctx)
            if result is None or result.objectmode:
                return False
            kernel.targetctx.insert_user_function(result.entry_point, result.fndesc, [result.library])
            kernel.add_overload(result)
            return True
    except Exception:  # noqa: BLE001 — another numba's internals: its own path does the load
        return False
