"""The one exception base of ``server.analysis``."""

from __future__ import annotations


class AnalysisError(ValueError):
    """Inputs the analysis refuses (wrong shapes, missing keys, too little data, bad options)."""
