"""ptc: characterize image sensors with the photon transfer method.

Data flows one way, one module per stage::

    files ─► ingest ─► group ─► stats (accumulate) ─► estimate (bins) ─► fit ─► results ─► report

The command-line interface in :mod:`ptc.cli` is a thin layer over these modules.
"""

__version__ = "0.1.0"
