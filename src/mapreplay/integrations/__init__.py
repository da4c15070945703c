"""Plug-ins that put the map-based replay memory into other RL libraries.

Each lives in its own module and imports its library only when that module is imported
(``import mapreplay`` never pulls in Stable-Baselines3):

- :mod:`mapreplay.integrations.sb3`: ``GWRReplayBuffer`` for Stable-Baselines3's DDPG, TD3 and
  SAC (``pip install mapreplay[sb3]``).
"""
