"""Plug-ins that put the project's memories into other RL libraries.

Each lives in its own module and imports its library only when that module is imported
(``import mapreplay`` never pulls in Stable-Baselines3 or TorchRL):

- :mod:`mapreplay.integrations.sb3`: ``GWRReplayBuffer``, ``ReservoirReplayBuffer`` and
  ``CoverageReplayBuffer`` for Stable-Baselines3's DDPG, TD3 and SAC, and for CleanRL's scripts,
  which build SB3's buffer by hand (``pip install mapreplay[sb3]``);
- :mod:`mapreplay.integrations.torchrl`: ``ReservoirWriter`` and ``CoverageWriter`` (TorchRL
  Writers) and ``GWRReplayBuffer`` (a ``torchrl.data.ReplayBuffer``) (``pip install mapreplay[torchrl]``).
"""
