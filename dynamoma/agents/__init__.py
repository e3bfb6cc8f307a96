"""Agents: map a DOMM observation to the whole-body controller's targets (no simulator
imports, so they drive a real robot given the same observation)."""

from dynamoma.agents.diffusion import DynamomaAgent
from dynamoma.agents.model_based import AGENTS, CloseRule, GraspAgent, ObjectTracker, make_agent
from dynamoma.agents.rl import RLAgent

# The learned agents (torch is imported only when one is built).
AGENTS[DynamomaAgent.name] = DynamomaAgent
AGENTS[RLAgent.name] = RLAgent

__all__ = ["AGENTS", "CloseRule", "GraspAgent", "ObjectTracker", "RLAgent", "make_agent"]
