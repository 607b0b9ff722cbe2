"""Demonstration experts: the interface (``base``) and the per-task implementations."""

from swim_demos.experts.base import (
    Expert, ExpertPlanError, ExpertUnavailable, SearchStats, get_expert, min_pairwise_distance,
    register_expert, sequence_distance,
)

__all__ = ["Expert", "ExpertPlanError", "ExpertUnavailable", "SearchStats", "get_expert",
           "min_pairwise_distance", "register_expert", "sequence_distance"]
