"""Loading cached numba specializations without numba's registry set-up (ptc.core.numba_cache).

Each test compiles its own small kernel in a module under its temporary directory, so its numba cache is its
own (no other test process writes it) and a fresh clone behaves as a warm one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("numba")

#: A kernel that allocates (numba's runtime, NRT) and returns an integer, and the check a process runs on it.
KERNEL_SOURCE = textwrap.dedent('''
    import numba
    import numpy as np


    @numba.njit(cache=True, nogil=True)
    def squares(values, offset):
        out = np.zeros(values.size, dtype=np.int64)
        total = offset
        for i in range(values.size):
            out[i] = np.int64(values[i]) * np.int64(values[i])
            total += out[i]
        return total
    ''')
CHECK = textwrap.dedent('''
    import json, sys
    import numpy as np
    from ptc.core.numba_cache import call_cached, load_cached
    import cached_kernel
    args = (np.arange(7, dtype=np.uint16), 3)
    loaded = load_cached(cached_kernel.squares, args)
    value = int(call_cached(cached_kernel.squares, *args))
    registries = "numba.np.arraymath" in sys.modules
    print(json.dumps({"loaded": loaded, "registries": registries, "value": value,
                      "misses": sum(cached_kernel.squares.stats.cache_misses.values())}))
    ''')
EXPECTED = sum(i * i for i in range(7)) + 3


def _run(folder: Path) -> dict:
    """The check run in a fresh process with the kernel's module on its path."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": f"{folder}{os.pathsep}{root}"}
    done = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env, check=True)
    return json.loads(done.stdout)


@pytest.mark.slow
def test_a_cached_specialization_loads_without_the_registries(tmp_path):
    (tmp_path / "cached_kernel.py").write_text(KERNEL_SOURCE)
    first = _run(tmp_path)  # an empty cache: numba's own path compiles it (and sets everything up)
    assert first == {"loaded": False, "registries": True, "value": EXPECTED, "misses": 1}
    second = _run(tmp_path)  # from the cache, light: no compilation, numba's registries never imported
    assert second == {"loaded": True, "registries": False, "value": EXPECTED, "misses": 0}


@pytest.mark.slow
def test_a_disabled_kernel_is_not_loaded(tmp_path):
    (tmp_path / "cached_kernel.py").write_text(KERNEL_SOURCE)
    assert _run(tmp_path)["value"] == EXPECTED  # the uint16 specialization is in the cache now
    sys.path.insert(0, str(tmp_path))
    try:
        import cached_kernel
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("cached_kernel", None)
    from ptc.core.numba_cache import load_cached

    assert cached_kernel.squares(np.arange(3, dtype=np.int32), 1) == 6  # another specialization, compiled here
    cached_kernel.squares.disable_compile()
    assert not load_cached(cached_kernel.squares, (np.arange(7, dtype=np.uint16), 3))
    assert len(cached_kernel.squares.overloads) == 1


#: The loads a large burst's fit begins with (accumulate and estimate), then which of numba's registries are there.
FIT_LOADS = textwrap.dedent('''
    import json, sys
    from ptc.accumulate import kernels
    from ptc.estimate import compiled
    kernels._load(("uint16",))
    compiled._load()
    print(json.dumps({"per_frame": bool(kernels._ready) and bool(kernels._pair_sums_lines_ready),
                      "estimate": sorted(compiled._ready), "registries": "numba.np.linalg" in sys.modules}))
    ''')


@pytest.mark.slow
def test_the_fit_loads_its_kernels_without_the_registries():
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    warm = "from ptc.accumulate import kernels; from ptc.estimate import compiled; " \
           "kernels.wait_until_loaded(); compiled.wait_until_loaded()"
    subprocess.run([sys.executable, "-c", warm], env=env, check=True)  # compiles into the cache on a fresh clone
    done = subprocess.run([sys.executable, "-c", FIT_LOADS], capture_output=True, text=True, env=env, check=True)
    assert json.loads(done.stdout) == {"per_frame": True, "estimate": ["uint32"], "registries": False}
