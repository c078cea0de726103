"""Shared test settings: headless plotting, and a repository-root fixture."""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# One BLAS thread, as the command line and nodes run: small products stall otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source checkout (config/, calib/, bags/ live here)."""
    return REPO


@pytest.fixture
def strict():
    """RuntimeWarnings raise (the fuzz tests: a handled case prints none); the
    package's own log warnings (skipped records, flooded frames) are expected and muted."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        logging.disable(logging.WARNING)
        try:
            yield
        finally:
            logging.disable(logging.NOTSET)
