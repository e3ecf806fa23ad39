"""Closed-loop evaluation: policies (oracle, random, checkpoints), rollouts, RLBench/COLOSSEUM suites, stats."""

from tgm.evaluate.plan import SUITES, EvaluationError, plan_episodes, resolve_settings
from tgm.evaluate.policies import (
                                 OraclePolicy,
                                 Policy,
                                 PolicyLoadError,
                                 RandomPolicy,
                                 load_policy,
)
from tgm.evaluate.rollout import FAILURE_CAUSES, run_episode
from tgm.evaluate.suites import evaluate, evaluate_from_config

__all__ = ["Policy", "OraclePolicy", "RandomPolicy", "load_policy", "PolicyLoadError", "run_episode",
           "FAILURE_CAUSES", "evaluate", "evaluate_from_config", "plan_episodes", "resolve_settings", "SUITES", "EvaluationError"]
