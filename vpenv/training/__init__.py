"""What makes the shipped artifacts: detector data generation, classifier training, int8
calibration, cards, the replays of live episodes (:mod:`vpenv.training.replay_build`), and the
SB3 policy training (:mod:`vpenv.training.sb3`).

These drive the simulator; :mod:`vpenv.grasp` is the detector alone.
"""
