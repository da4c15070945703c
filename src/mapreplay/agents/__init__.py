"""Agents that learn from a replay memory."""

from mapreplay.agents.ddpg import DDPG
from mapreplay.agents.protocol import Agent

__all__ = ["DDPG", "Agent"]
