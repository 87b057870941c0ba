"""``--actor oracle``: the privileged ceiling actor of each suite, as the suite declares it.

A suite names its oracle in :attr:`memarena.suites.SuiteSpec.oracle` (a lazy ``"module:object"``
string, imported only when the suite runs). A suite without one raises ``UsageError`` naming the
suites that have one.
"""

from __future__ import annotations

from typing import Any

from memarena.errors import UsageError
from memarena.registry import SUITES, load_object
from memarena.suites import SuiteSpec


def suites_with_oracle() -> list[str]:
    return [name for name in SUITES.names() if SUITES.get(name).oracle]


def make_oracle(suite: SuiteSpec, **options: Any) -> Any:
    """The suite's privileged scripted ceiling (the oracle its SuiteSpec declares; MIKASA-Robo ships one)."""
    if not suite.oracle:
        raise UsageError(f"no oracle actor for suite {suite.name!r}; suites with one: {', '.join(suites_with_oracle())}")
    return load_object(suite.oracle)(suite, **options)
