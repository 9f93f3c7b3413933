"""Gymnasium registration of the darl environments (filled in by the adapters module).

Importing it (``import darl`` does) also installs the fork guard of
:mod:`darl.envs.forksafe`."""

from darl.envs import forksafe  # noqa: F401  (registers the at-fork hook)


def register_all() -> None:
    """Register the Gymnasium ids (idempotent)."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover
        return
    specs = {
        "darl/ObstacleAvoidance-v0": ("ObstacleAvoidanceEnv", "obstacle_avoidance_vec"),
        "darl/CatMouseVsExperts-v0": ("CatMouseVsExpertsEnv", "catmouse_vs_experts_vec"),
    }
    for env_id, (entry, vector_entry) in specs.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"darl.envs.gym_envs:{entry}",
                vector_entry_point=f"darl.envs.vector:{vector_entry}",
            )
