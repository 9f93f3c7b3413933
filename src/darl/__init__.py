"""darl: divergent adversarial reinforcement learning for close-range spacecraft operations.

Importing the package registers the Gymnasium environments ``darl/ObstacleAvoidance-v0`` and
``darl/CatMouseVsExperts-v0``.
"""

__version__ = "0.1.0"

from darl.envs import registration as _registration  # noqa: E402

_registration.register_all()
