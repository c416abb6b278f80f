"""The fit pipeline's start-up imports: scipy.special (~0.14 s) waits until the estimate's kernel loader asks for it."""

import subprocess
import sys

PROBE = ("import sys\n"
         "import ptc.characterize.burst, ptc.cli.fit\n"
         "print('AT_IMPORT', 'scipy.special' in sys.modules)\n"
         "sys.modules['ptc.estimate.fused'] = None  # the kernels cannot load (no numba): quick, and the loader goes on\n"
         "from ptc.estimate import compiled\n"
         "compiled.start_loading()\n"
         "compiled.finish_loading()\n"
         "print('AFTER_LOAD', 'scipy.special' in sys.modules, bool(compiled._ready))\n")


def test_scipy_special_loads_beside_the_reading_not_at_import():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["AT_IMPORT", "False", "AFTER_LOAD", "True", "False"], out
