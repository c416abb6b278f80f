"""ptc: characterize image sensors with the photon transfer method.

The public surface, re-exported here (imported on first use, so ``import ptc`` and ``ptc --help`` stay
light)::

    import ptc
    result = ptc.fit(["burst/1.dng", "burst/2.dng", ...])   # what `ptc fit` runs -> ptc.FitResult
    result.summary["gain_e_per_dn"].value, result.to_json()
    ptc.load_result(text)                     # a saved ptc.fit/1 document (JSON text) as plain data

The stages behind it, one package each, importing only downwards, are described in
docs/architecture.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ptc.core.version import __version__

if TYPE_CHECKING:
    from ptc.characterize.burst import characterize as fit
    from ptc.core.results import FitResult, load_result

__all__ = ["fit", "FitResult", "load_result", "__version__"]

#: Public name → (the module that defines it, its name there). The entry point is ``fit`` (like the
#: command), not ``characterize``: that name is the package of flows, ``ptc.characterize``.
_PUBLIC = {"fit": ("ptc.characterize.burst", "characterize"), "FitResult": ("ptc.core.results", "FitResult"),
           "load_result": ("ptc.core.results", "load_result")}


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        module, attribute = _PUBLIC[name]
        return getattr(importlib.import_module(module), attribute)
    raise AttributeError(f"module 'ptc' has no attribute {name!r}")
