"""Prometheus metrics of the station, on a registry owned by the app (no module-global state).

:class:`LoopMetrics` is the control loop's :class:`~server.station.control_loop.TickObserver`: the loop
calls ``on_tick`` once per tick (a few microseconds of counter updates, no I/O). ``/metrics``
renders the registry in Prometheus' text format. :meth:`LoopMetrics.watch_recorder` adds the
recorder's health (read at scrape time): ``blendagger_recorder_healthy``, ``..._disk_full``,
``..._pending_ticks``, ``..._disk_free_bytes`` and the counters ``..._failures_total`` (episodes
whose recording failed) and ``..._write_errors_total`` (failed write attempts). Cameras: the age
of each frame the loop used (``blendagger_camera_frame_age_seconds{camera}``, capture to
observation) and the ticks each camera was stale (``blendagger_camera_stale_ticks_total{camera}``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from prometheus_client.registry import Collector

from server.station.loop_types import TickStats
from server.station.recorder_health import RecorderHealth

CONTENT_TYPE = CONTENT_TYPE_LATEST

_PERIOD_BUCKETS_S = (0.025, 0.03, 0.032, 0.033, 0.034, 0.035, 0.04, 0.05, 0.067, 0.1, 0.25)
_LATENESS_BUCKETS_S = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.0167, 0.033, 0.1)
_LATENCY_BUCKETS_S = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
_FRAME_AGE_BUCKETS_S = (0.005, 0.01, 0.02, 0.033, 0.05, 0.067, 0.1, 0.2, 0.5, 1.0)


class LoopMetrics:
    """Loop period, lateness, overruns, policy latency, operator latency, connected clients."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry or CollectorRegistry()
        r = self.registry

        def histogram(name: str, documentation: str, buckets: tuple[float, ...]) -> Histogram:
            return Histogram(name, documentation, buckets=buckets, registry=r)

        self.period = histogram(
            "blendagger_loop_period_seconds", "Time between tick starts", _PERIOD_BUCKETS_S
        )
        self.lateness = histogram(
            "blendagger_loop_lateness_seconds",
            "How late a tick started after its deadline",
            _LATENESS_BUCKETS_S,
        )
        self.work = histogram("blendagger_loop_work_seconds", "Time spent inside a tick", _LATENESS_BUCKETS_S)
        # work = cpu + off-cpu: a slow tick with a large off-CPU part waited (a lock, another
        # process on its CPU, its vCPU descheduled by the host); one with a large CPU part computed
        self.work_cpu = histogram(
            "blendagger_loop_work_cpu_seconds",
            "CPU time the loop thread used inside a tick",
            _LATENESS_BUCKETS_S,
        )
        self.off_cpu = histogram(
            "blendagger_loop_work_off_cpu_seconds",
            "Time inside a tick when the loop thread was not running (blocked, preempted, or its "
            "vCPU descheduled by the host)",
            _LATENESS_BUCKETS_S,
        )
        self.overruns = Counter(
            "blendagger_loop_overruns_total", "Ticks that overran or were missed", registry=r
        )
        self.ticks = Counter("blendagger_loop_ticks_total", "Ticks executed", registry=r)
        self.no_policy = Counter(
            "blendagger_ticks_without_policy_action_total",
            "Episode ticks that had no policy action (the robot held)",
            registry=r,
        )
        self.policy_latency = histogram(
            "blendagger_policy_latency_seconds",
            "Inference latency (EMA seen by the chunk broker)",
            _LATENCY_BUCKETS_S,
        )
        self.input_latency = histogram(
            "blendagger_operator_input_to_command_seconds",
            "From receiving an operator input to the adapter command that applied it",
            _LATENESS_BUCKETS_S,
        )
        self.clients = Gauge(
            "blendagger_connected_clients", "Connected operator/watcher websockets", registry=r
        )
        self.camera_age = Histogram(
            "blendagger_camera_frame_age_seconds",
            "Age of the camera frame a tick used, from capture to observation",
            ["camera"],
            buckets=_FRAME_AGE_BUCKETS_S,
            registry=r,
        )
        self.camera_stale = Counter(
            "blendagger_camera_stale_ticks_total",
            "Ticks when the camera was stale or failed (the robot holds in an episode)",
            ["camera"],
            registry=r,
        )
        self.rejected_frames = Counter(
            "blendagger_operator_frames_rejected_total", "Operator frames refused", ["reason"], registry=r
        )

    def on_tick(self, stats: TickStats) -> None:
        self.ticks.inc()
        if stats.interval_s > 0:
            self.period.observe(stats.interval_s)
        self.lateness.observe(max(0.0, stats.lateness_s))
        self.work.observe(stats.work_s)
        self.work_cpu.observe(stats.work_usage.cpu_s)
        self.off_cpu.observe(stats.off_cpu_s)
        if stats.overrun or stats.missed_ticks:
            self.overruns.inc(max(1, stats.missed_ticks))
        if stats.input_to_command_s is not None:
            self.input_latency.observe(stats.input_to_command_s)
        if stats.policy_latency_s is not None:
            self.policy_latency.observe(stats.policy_latency_s)
        if stats.in_episode and not stats.policy_available:
            self.no_policy.inc()
        for camera, age_s in stats.camera_ages_s:
            if age_s >= 0:  # -1: no frame yet
                self.camera_age.labels(camera).observe(age_s)
        for camera in stats.stale_cameras:
            self.camera_stale.labels(camera).inc()

    def watch_recorder(self, health: Callable[[], RecorderHealth]) -> None:
        """Export ``health()`` (e.g. ``Recorder.health``) at every scrape."""
        self.registry.register(RecorderCollector(health))

    def render(self) -> bytes:
        return generate_latest(self.registry)


class RecorderCollector(Collector):
    """The recorder's health as gauges and counters, read when scraped."""

    def __init__(self, health: Callable[[], RecorderHealth]) -> None:
        self._health = health

    def collect(self) -> Iterator[Metric]:
        h = self._health()
        yield GaugeMetricFamily(
            "blendagger_recorder_healthy", "1 when the recorder can record new episodes, else 0", value=h.ok
        )
        yield GaugeMetricFamily(
            "blendagger_recorder_disk_full", "1 while writes fail for lack of disk space", value=h.disk_full
        )
        yield GaugeMetricFamily(
            "blendagger_recorder_pending_ticks",
            "Ticks held in memory, not yet on disk",
            value=h.pending_ticks,
        )
        if h.free_bytes is not None:
            yield GaugeMetricFamily(
                "blendagger_recorder_disk_free_bytes", "Free bytes on the recording disk", value=h.free_bytes
            )
        yield CounterMetricFamily(
            "blendagger_recorder_failures", "Episodes whose recording failed", value=h.n_failed_episodes
        )
        yield CounterMetricFamily(
            "blendagger_recorder_write_errors",
            "Failed episode writes (a full disk, I/O errors); every retry counts",
            value=h.n_write_errors,
        )
