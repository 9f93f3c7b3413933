"""Gymnasium registration of the darl environments (filled in by the adapters module)."""


def register_all() -> None:
    """Register the Gymnasium ids (idempotent)."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover
        return
    specs = {
        "darl/ObstacleAvoidance-v0": "darl.envs.gym_envs:ObstacleAvoidanceEnv",
        "darl/CatMouseVsExperts-v0": "darl.envs.gym_envs:CatMouseVsExpertsEnv",
    }
    for env_id, entry in specs.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry)
