"""Which real simulators this machine has, and the marks of a test that needs MIKASA-Robo: one
definition, so every such test is selected by ``-m mikasa`` / ``-m sim`` and skipped for the same
reason where the simulator is missing."""

from __future__ import annotations

import importlib.util

import pytest


def installed(*modules: str) -> bool:
    """Whether every one of ``modules`` can be imported here (without importing it)."""
    return all(importlib.util.find_spec(m) is not None for m in modules)


HAVE_MIKASA = installed("mani_skill", "mikasa_robo_suite")
MIKASA_MISSING = "mani_skill / mikasa-robo-suite not installed (bash scripts/setup.sh installs them)"
NEEDS_MIKASA = [pytest.mark.mikasa, pytest.mark.sim, pytest.mark.skipif(not HAVE_MIKASA, reason=MIKASA_MISSING)]


def needs_mikasa(test):
    """Marks one test as :data:`NEEDS_MIKASA` marks a module (``pytestmark = NEEDS_MIKASA``)."""
    for mark in NEEDS_MIKASA:
        test = mark(test)
    return test
