"""Planning: every episode of a run is an :class:`EpisodeKey` decided before the first one runs."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from memarena.episode import EpisodeKey
from memarena.errors import UsageError
from memarena.suites import ProtocolCard

#: Planned episodes one run may hold (each needs a row file and a manifest entry).
MAX_PLANNED_EPISODES = 1_000_000


@dataclass(frozen=True)
class Plan:
    """The planned keys in execution order and whether they cover the card's full protocol."""

    keys: tuple[EpisodeKey, ...]
    on_protocol: bool


def make_plan(card: ProtocolCard, tasks: tuple[str, ...] | None = None, episodes: int | None = None,
              limit: int | None = None) -> Plan:
    """Keys for ``card``: the chosen tasks (all by default), the first ``episodes`` of each task
    (the card's count by default), then the first ``limit`` keys overall.

    Any subset is marked ``on_protocol=False`` in the rows, so it never enters a ranking.
    """
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit must be at least 1, got {limit}")
    specs = [card.task(t) for t in tasks] if tasks else list(card.tasks)
    planned = sum(episodes or spec.episodes for spec in specs)
    size = planned if limit is None else min(planned, limit)
    if size > MAX_PLANNED_EPISODES:
        raise UsageError(f"the plan holds {size:,} episodes, more than the {MAX_PLANNED_EPISODES:,} one run may plan; "
                         "select fewer with --tasks, --episodes or --limit")
    # keys are made lazily, so a huge --episodes with a small --limit costs only the limit
    keys = itertools.islice((card.key(spec, i) for spec in specs for i in range(episodes or spec.episodes)), size)
    full = not tasks and (episodes is None or all(episodes == s.episodes for s in specs))
    keys = tuple(keys)
    return Plan(keys, on_protocol=full and len(keys) == card.total_episodes)
