"""Is the station healthy? The loop ticks, the policy worker answers, the recorder can record.

:func:`assess` is pure: the station (:meth:`Station.health`) gathers its inputs, ``/healthz``
answers 200 with ``status: ok`` when :attr:`HealthReport.ok`, else 503 with the reasons.
Degraded when: the control loop is stalled (no fresh snapshot), the policy worker is down (the
chunk broker's last call failed, or a running episode has no policy action), the recorder is
unhealthy (thread stopped, a write failing, the disk full or below its free-space threshold), or
a camera is stale or failed (the snapshot's ``camera_error``: the robot holds in an episode).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from server.core.protocol import StateSnapshot
from server.station.recorder_health import RecorderHealth

MAX_SNAPSHOT_AGE_S = 1.0


@dataclass(frozen=True)
class HealthReport:
    ok: bool
    reasons: tuple[str, ...]  # empty when ok
    details: dict[str, Any]  # JSON-able facts for the probe's body

    def as_json(self) -> dict[str, Any]:
        return {"status": "ok" if self.ok else "degraded", "reasons": list(self.reasons), **self.details}


def assess(
    *,
    loop_alive: bool,
    snapshot: StateSnapshot,
    snapshot_age_s: float,
    worker_error: str,
    recorder: RecorderHealth,
) -> HealthReport:
    """The station's health from the loop, the chunk broker's last error and the recorder."""
    reasons: list[str] = []
    if not (loop_alive and snapshot_age_s < MAX_SNAPSHOT_AGE_S):
        reasons.append(f"control loop stalled: the last snapshot is {snapshot_age_s:.1f} s old")
    worker_ok = not worker_error
    if snapshot.camera_error:
        reasons.append(f"cameras: {snapshot.camera_error}")
    if worker_error:
        reasons.append(f"policy worker unavailable: {worker_error}")
    elif snapshot.episode_state == "running" and snapshot.holding and not snapshot.stale_cameras:
        worker_ok = False  # in an episode the robot holds only when no chunk covers the tick
        reasons.append(f"no policy action: {snapshot.hold_reason}")
    reasons.extend(recorder.reasons)
    details = {
        "tick": snapshot.tick,
        "snapshot_age_s": round(snapshot_age_s, 4),
        "episode_state": snapshot.episode_state,
        "mode": snapshot.mode,
        "policy_connected": not worker_error,
        "holding": snapshot.holding,
        "hold_reason": snapshot.hold_reason,
        "overruns": snapshot.overruns,
        "worker": {"ok": worker_ok, "error": worker_error},
        "cameras": {"ok": not snapshot.camera_error, "stale": list(snapshot.stale_cameras)},
        "recorder": {
            "ok": recorder.ok,
            "disk_full": recorder.disk_full,
            "free_bytes": recorder.free_bytes,
            "pending_ticks": recorder.pending_ticks,
            "failed_episodes": recorder.n_failed_episodes,
            "write_errors": recorder.n_write_errors,
            "last_failure": recorder.last_failure,
        },
    }
    return HealthReport(not reasons, tuple(reasons), details)
