"""Gymnasium environments.

* :mod:`vpenv.envs.viewpoint_env`: ``ViewpointGrasp-v0`` (:class:`ViewpointGraspEnv`).
* :mod:`vpenv.envs.views`: the K candidate views, feasibility, continuous (theta, phi) actions.
* :mod:`vpenv.envs.observation`: the observation space and its construction.
* :mod:`vpenv.envs.perception`: the object's points near the target from a depth image.
* :mod:`vpenv.envs.rendering`: the ``rgb_array`` picture (observer camera + 3-D overlays).
* :mod:`vpenv.envs.replay`: the replay env for fast SB3 training (``ViewpointGraspReplay-v0``);
  :mod:`vpenv.envs.replay_data`: the replay file it serves (built by :mod:`vpenv.training.replay_build`).
* :mod:`vpenv.envs.clutter_env`: ``ViewpointGraspClutter-v0``, views and a grasp in clutter with the arm
  (:mod:`vpenv.envs.clutter_views`: its options, candidate views and spaces).

Modules are imported on use; ``import vpenv`` only registers the ids.
"""
