"""Shared test set-up: quiet TensorFlow, fixed seeds, the path to ../shared."""

import os
import pathlib

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import pytest  # noqa: E402

SHARED = pathlib.Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture
def shared_dir():
    """../shared beside the checkout; skips the test when it is absent (users' machines)."""
    if not SHARED.is_dir():
        pytest.skip("../shared is absent: it exists beside the checkout in development and CI only")
    return SHARED
