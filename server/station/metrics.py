"""Prometheus metrics of the station, on a registry owned by the app (no module-global state).

:class:`LoopMetrics` is the control loop's :class:`~server.station.control_loop.TickObserver`: the loop
calls ``on_tick`` once per tick (a few microseconds of counter updates, no I/O). ``/metrics``
renders the registry in Prometheus' text format.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

from server.station.loop_types import TickStats

CONTENT_TYPE = CONTENT_TYPE_LATEST

_PERIOD_BUCKETS_S = (0.025, 0.03, 0.032, 0.033, 0.034, 0.035, 0.04, 0.05, 0.067, 0.1, 0.25)
_LATENESS_BUCKETS_S = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.0167, 0.033, 0.1)
_LATENCY_BUCKETS_S = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)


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

    def render(self) -> bytes:
        return generate_latest(self.registry)
