"""ptc: characterize image sensors with the photon transfer method.

The public surface, re-exported here (imported on first use, so ``import ptc`` and ``ptc --help`` stay
light)::

    import ptc
    result = ptc.characterize(["burst/1.dng", "burst/2.dng", ...])   # -> ptc.FitResult
    result.summary["gain_e_per_dn"].value, result.to_json()
    ptc.load_result(text)                     # a saved ptc.fit/1 document (JSON text) as plain data

The stages behind it, one package each, importing only downwards, are described in
docs/architecture.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ptc.core.version import __version__

if TYPE_CHECKING:
    from ptc.characterize.burst import characterize
    from ptc.core.results import FitResult, load_result

__all__ = ["characterize", "FitResult", "load_result", "__version__"]

#: Public name → the module that defines it.
_PUBLIC = {"characterize": "ptc.characterize.burst", "FitResult": "ptc.core.results",
           "load_result": "ptc.core.results"}


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'ptc' has no attribute {name!r}")
