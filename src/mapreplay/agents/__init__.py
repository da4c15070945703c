"""Agents that learn from a replay memory."""

from mapreplay.agents.ddpg import DDPG

__all__ = ["DDPG"]
