"""Fixtures of the CLI tests (the input layer's synthetic scenes)."""

from tests.io.conftest import random_pose, scene  # noqa: F401  (pytest fixtures)
