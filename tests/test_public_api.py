"""The public surface of ``import ptc``: a few names, loaded on first use."""

import subprocess
import sys
from pathlib import Path

from ptc.core.results import FitResult, load_result

DEMO = sorted((Path(__file__).resolve().parent.parent / "fixtures" / "demo").glob("*.dng"))


def test_import_ptc_loads_no_analysis_code():
    code = "import sys, ptc; print(sorted(m for m in sys.modules if m.startswith(('ptc.', 'numpy'))))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert loaded.strip() == "['ptc.core', 'ptc.core.version']"


def test_fit_is_the_documented_entry_point():
    import ptc.characterize.burst  # noqa: F401  (the package of flows must not shadow the entry point)

    result = ptc.fit([str(p) for p in DEMO])
    assert isinstance(result, ptc.FitResult) and ptc.FitResult is FitResult
    text = result.to_json()
    assert ptc.load_result(text) == load_result(text) and ptc.load_result(text)["schema"] == "ptc.fit/1"
    assert set(ptc.__all__) == {"fit", "FitResult", "load_result", "__version__"}
