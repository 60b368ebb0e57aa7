"""The session's novel-lighting set: the environments a fitted BRDF is judged under beside the
frames it was fitted to (the report's novel-lighting error, `rig brdf export`'s sphere renders,
the principled section)."""

from __future__ import annotations

from sim.environments import make_environment

#: the synthetic environments (`sim.environments`) of the novel-lighting set
NOVEL_ENVIRONMENTS = ("sunny", "sunset")


def novel_environments(height: int) -> dict:
    """{name: Environment} of the novel-lighting set at ``height`` rows (seed 0)."""
    return {k: make_environment(k, height=height, seed=0) for k in NOVEL_ENVIRONMENTS}


__all__ = ["NOVEL_ENVIRONMENTS", "novel_environments"]
