"""The fixed benchmark suites of scenes.

``"random100"`` (the paper's 100 random scenes, seeds 10000..10099 with the code defaults of
:class:`~mrnav_ros.core.random_scenes.RandomSceneParams`, so editing the training YAML never
changes the benchmark), ``"validation200"`` (200 more from the same distribution, for choosing
among checkpoints) and ``"named"`` (the five named scenes). Each is built for the spec's team
size N (``random100`` and ``validation200``: the same seeds, starts and goals drawn for N;
``named``: the scene files' starts for N); ``random100_n2`` .. ``random100_n6`` name the
random100 scenes of one team size and refuse a spec of another.
"""

from __future__ import annotations

import functools

from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.scenarios import NAMED_SCENARIOS, Scenario, ScenarioError, load_scenario
from mrnav_ros.core.spec import TEAM_SIZES, TeamSpec

__all__ = ["RANDOM100_SEEDS", "SUITES", "TEAM_SUITES", "VALIDATION200_SEEDS",
           "evaluation_suite"]

RANDOM100_SEEDS: tuple[int, ...] = tuple(10_000 + i for i in range(100))
"""Seeds of the ``random100`` evaluation suite (paper Sec. IV-C: 100 random scenarios)."""

VALIDATION200_SEEDS: tuple[int, ...] = tuple(20_000 + i for i in range(200))
"""Seeds of the ``validation200`` suite: the same distribution as ``random100``, disjoint from it
and from the training pools (``mrnav_ros.sim.scene_bank.POOL_SEED_BASE`` = 2,000,000 upwards), for
choosing among checkpoints without touching the benchmark."""

TEAM_SUITES: dict[str, int] = {f"random100_n{n}": n for n in TEAM_SIZES}
"""The per-team-size benchmarks ``random100_n2`` .. ``random100_n6``: the random100 seeds and
code defaults, generated for a team of that many robots (starts and goals that fit it). Each
needs a spec with that ``n_robots``; ``random100_n3`` is ``random100``."""

SUITES: tuple[str, ...] = ("random100", "named", "validation200", *TEAM_SUITES)
"""Names accepted by :func:`evaluation_suite`."""


@functools.lru_cache(maxsize=8)
def _suite(name: str, spec: TeamSpec) -> tuple[Scenario, ...]:
    """Build a suite once per (name, spec)."""
    if name in TEAM_SUITES:
        if spec.n_robots != TEAM_SUITES[name]:
            raise ScenarioError(f"evaluation suite {name!r} is for a team of "
                                f"{TEAM_SUITES[name]} robots, the team spec has n_robots = "
                                f"{spec.n_robots}")
        name = "random100"
    seeds = {"random100": RANDOM100_SEEDS, "validation200": VALIDATION200_SEEDS}.get(name)
    if seeds is not None:
        params = RandomSceneParams()
        return tuple(random_scenario(seed, spec, params) for seed in seeds)
    if name == "named":
        return tuple(load_scenario(n, spec) for n in NAMED_SCENARIOS)
    raise ScenarioError(f"evaluation suite {name!r}: unknown suite; known: {list(SUITES)}")


def evaluation_suite(name: str, spec: TeamSpec) -> list[Scenario]:
    """The fixed scenes of a suite: ``"random100"``, ``"named"`` or ``"validation200"``."""
    if name not in SUITES:
        raise ScenarioError(f"evaluation suite {name!r}: unknown suite; known: {list(SUITES)}")
    return list(_suite(name, spec))
