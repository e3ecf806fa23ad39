"""Closed-loop evaluation: policies (oracle, random, checkpoints), rollouts, RLBench/COLOSSEUM suites, stats."""

from tgm.evaluate.policies import (
                                 OraclePolicy,
                                 Policy,
                                 PolicyLoadError,
                                 RandomPolicy,
                                 load_policy,
)
from tgm.evaluate.rollout import FAILURE_CAUSES, run_episode
from tgm.evaluate.suites import (
                                 SUITES,
                                 EvaluationError,
                                 evaluate,
                                 evaluate_from_config,
                                 plan_episodes,
                                 resolve_settings,
)

__all__ = ["Policy", "OraclePolicy", "RandomPolicy", "load_policy", "PolicyLoadError", "run_episode",
           "FAILURE_CAUSES", "evaluate", "evaluate_from_config", "plan_episodes", "resolve_settings", "SUITES", "EvaluationError"]
