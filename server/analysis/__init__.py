"""Analysis of recorded episodes: the paper's metrics, Bayes factors and the report.

numpy + scipy only (matplotlib, optional, for the report's figures); never imports torch.

* ``interventions``: segmentation, action discontinuity, timing, alpha, collection time;
* ``state_distance``, ``frechet``: kNN state distance / highly-OOD share, trajectory distance;
* ``responsiveness``: the 20% rule and the median onset-to-control latency;
* ``bayes`` (JZS t tests, BIC), ``anova_bf`` (JZS RM-ANOVA as anovaBF), ``comparison``;
* ``episode_metrics``, ``pipeline``, ``results``, ``report``: from episode files to report.md;
* ``signed_rank_bf`` (van Doorn et al.'s rank-based BF), ``reliability`` (Cronbach's alpha),
  ``study_pipeline``, ``study_comparison``, ``study_report``: a user study export to its report.
"""

from server.analysis.anova_bf import Factor, effect_bf10, rm_anova_jzs_bf10
from server.analysis.bayes import (
    interpret,
    jzs_bf10,
    log_jzs_bf10,
    paired_bf10,
    rm_anova_bf10,
    two_sample_bf10,
)
from server.analysis.comparison import Comparison, compare
from server.analysis.episode_metrics import (
    EpisodeMetrics,
    MetricsConfig,
    TrainingData,
    compute_episode_metrics,
    method_of,
)
from server.analysis.exceptions import AnalysisError
from server.analysis.frechet import SegmentMatch, closest_segment, discrete_frechet
from server.analysis.interventions import (
    Intervention,
    MeanSd,
    action_discontinuities,
    alpha_during_interventions,
    collection_time_s,
    intervention_timing,
    segment_interventions,
)
from server.analysis.reliability import cronbach_alpha
from server.analysis.report import render_report
from server.analysis.responsiveness import (
    NeverReached,
    matching_ticks,
    median_responsiveness,
    response_latencies,
)
from server.analysis.results import ExperimentResults, success_table
from server.analysis.signed_rank_bf import signed_rank_bf10
from server.analysis.state_distance import StateDistanceConfig, StateIndex

__all__ = [
    "AnalysisError",
    "Comparison",
    "EpisodeMetrics",
    "ExperimentResults",
    "Factor",
    "Intervention",
    "MeanSd",
    "MetricsConfig",
    "NeverReached",
    "SegmentMatch",
    "StateDistanceConfig",
    "StateIndex",
    "TrainingData",
    "action_discontinuities",
    "alpha_during_interventions",
    "closest_segment",
    "collection_time_s",
    "compare",
    "compute_episode_metrics",
    "cronbach_alpha",
    "discrete_frechet",
    "effect_bf10",
    "interpret",
    "intervention_timing",
    "jzs_bf10",
    "log_jzs_bf10",
    "matching_ticks",
    "median_responsiveness",
    "method_of",
    "paired_bf10",
    "render_report",
    "response_latencies",
    "rm_anova_bf10",
    "rm_anova_jzs_bf10",
    "segment_interventions",
    "signed_rank_bf10",
    "success_table",
    "two_sample_bf10",
]
