"""The simulated benchmark: PyBullet world, Panda, cameras, tasks, experts, COLOSSEUM perturbations.

Importing it registers every task with gymnasium (``tgm.sim.registration``); ``tgm.sim.TgmEnv`` is the
environment class (imported on first use).
"""

from tgm.sim.registration import register_envs

register_envs()


def __getattr__(name):
    if name == "TgmEnv":
        from tgm.sim.env import TgmEnv

        return TgmEnv
    raise AttributeError(name)
