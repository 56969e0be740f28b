"""State distance to the training data in joint space (the paper's kNN novelty measure).

* **State distance** of a state x: the mean Euclidean distance from x to its k = 10 nearest
  training states (Angiulli & Pizzuti 2002). The training data is the base demonstrations plus
  the interventions of earlier rounds of the same method's lineage (see ``episode_metrics``).
* **Highly OOD** state: one whose state distance exceeds the 99th percentile of the training
  data's own state distances, each computed leave-one-out (a training state's k neighbours are
  found among the *other* training states, so it is not its own neighbour at distance 0).
  A duplicate of a training state is still a neighbour: only the point itself is left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]

DEFAULT_NEIGHBOURS = 10
DEFAULT_OOD_PERCENTILE = 99.0


@dataclass(frozen=True)
class StateDistanceConfig:
    neighbours: int = DEFAULT_NEIGHBOURS  # k of the kNN mean distance
    ood_percentile: float = DEFAULT_OOD_PERCENTILE  # of the training LOO distances, in [0, 100]

    def __post_init__(self) -> None:
        if self.neighbours < 1:
            raise AnalysisError(f"neighbours must be >= 1, got {self.neighbours}")
        if not 0.0 <= self.ood_percentile <= 100.0:
            raise AnalysisError(f"ood_percentile must be in [0, 100], got {self.ood_percentile}")


@dataclass(frozen=True)
class StateIndex:
    """A kNN index over training states (N, D) and the highly-OOD threshold derived from them."""

    states: FloatArray  # (N, D)
    config: StateDistanceConfig = field(default_factory=StateDistanceConfig)
    tree: cKDTree = field(init=False, repr=False)
    threshold: float = field(init=False)  # state distance above which a state is highly OOD

    def __post_init__(self) -> None:
        states = np.asarray(self.states, dtype=np.float64)
        if states.ndim != 2 or not np.isfinite(states).all():
            raise AnalysisError(f"training states must be a finite (N, D) array, got {states.shape}")
        if states.shape[0] < self.config.neighbours + 1:
            raise AnalysisError(
                f"need at least {self.config.neighbours + 1} training states for "
                f"{self.config.neighbours} leave-one-out neighbours, got {states.shape[0]}"
            )
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "tree", cKDTree(states))
        loo = self.leave_one_out_distances()
        object.__setattr__(self, "threshold", float(np.percentile(loo, self.config.ood_percentile)))

    @property
    def dim(self) -> int:
        return int(self.states.shape[1])

    def distances(self, queries: npt.ArrayLike) -> FloatArray:
        """(Q,) mean distance of each query state (Q, D) to its k nearest training states."""
        points = np.asarray(queries, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise AnalysisError(f"queries must be (Q, {self.dim}), got shape {points.shape}")
        if points.shape[0] == 0:
            return np.zeros(0)
        k = self.config.neighbours
        nearest, _ = self.tree.query(points, k=k)  # (Q, k) (or (Q,) when k == 1)
        means: FloatArray = np.asarray(nearest, dtype=np.float64).reshape(points.shape[0], k).mean(axis=1)
        return means

    def leave_one_out_distances(self) -> FloatArray:
        """(N,) each training state's mean distance to its k nearest *other* training states."""
        k = self.config.neighbours
        nearest, index = self.tree.query(self.states, k=k + 1)  # (N, k + 1)
        own = np.arange(self.states.shape[0])[:, None]
        is_self = index == own  # (N, k + 1): where the query found itself
        # Drop the query itself; if a duplicate shadowed it (it was not returned), drop the
        # farthest of the k + 1 instead, which leaves the k nearest others.
        missing = ~is_self.any(axis=1)
        is_self[missing, k] = True
        kept = nearest[~is_self].reshape(self.states.shape[0], k)
        return np.asarray(kept.mean(axis=1), dtype=np.float64)

    def ood_share(self, queries: npt.ArrayLike) -> float:
        """Share of query states whose state distance exceeds the threshold (nan if none)."""
        values = self.distances(queries)
        return float((values > self.threshold).mean()) if values.size else float("nan")
