"""Evaluation: classification metrics, the seed-000 protocol and its figures."""

from terragp.evaluation.classification import (
    RejectionCurve,
    classification_summary,
    misclassification_vs_rejection,
    normalized_entropy,
    pr_points,
    roc_points,
)
from terragp.evaluation.traversability_experiment import (
    ExperimentConfig,
    cross_validate,
    reproduce_traversability,
)

__all__ = [
    "ExperimentConfig",
    "RejectionCurve",
    "classification_summary",
    "cross_validate",
    "misclassification_vs_rejection",
    "normalized_entropy",
    "pr_points",
    "reproduce_traversability",
    "roc_points",
]
