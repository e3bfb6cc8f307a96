"""Agents: map a DOMM observation to the whole-body controller's targets (no simulator
imports, so they drive a real robot given the same observation)."""

from dynamoma.agents.diffusion import DynamomaAgent
from dynamoma.agents.model_based import AGENTS, CloseRule, GraspAgent, ObjectTracker, make_agent

# The learned predictor's agent (torch is imported only when one is built).
AGENTS[DynamomaAgent.name] = DynamomaAgent

__all__ = ["AGENTS", "CloseRule", "GraspAgent", "ObjectTracker", "make_agent"]
