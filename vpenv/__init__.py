"""vpenv: viewpoint selection for grasp detection as a Gymnasium environment."""

from __future__ import annotations

__version__ = "0.1.0"

try:  # registration needs only gymnasium; the env module is imported lazily by gym.make
    from gymnasium.envs.registration import register, registry

    if "ViewpointGrasp-v0" not in registry:
        register(id="ViewpointGrasp-v0", entry_point="vpenv.envs.viewpoint_env:ViewpointGraspEnv")
    if "ViewpointGraspReplay-v0" not in registry:
        register(id="ViewpointGraspReplay-v0", entry_point="vpenv.envs.replay:ReplayViewpointEnv")
except ImportError:  # pragma: no cover - gymnasium is a hard dependency
    pass

__all__ = ["__version__"]
