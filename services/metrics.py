"""The service's metrics: every name, type, label and meaning defined once, in `METRICS`.

Inside Ray (the learner, rollout and evaluation actors) they are `ray.util.metrics` objects,
exported by Ray's metrics agent on each node's metrics export port with the prefix `ray_`
(Prometheus finds the agents through the service-discovery file Ray writes); in the inline
backend `prometheus_client` serves the same set on `run.metrics_address:run.metrics_port`.
`deploy/prometheus/prometheus.yml` renames `ray_tagrl_*` back to `tagrl_*`, so the dashboards
query one name whichever exporter recorded it. docs/metrics.md is the table of `METRICS`
(a test keeps the two equal).

Labels stay few-valued: `group` (time-offset group, < G), `worker` (rollout worker, < W),
`role` (learner, rollout, eval), `rank` (data-parallel learner, < ray.num_learners), `layout`.
Nothing per env or per step.
"""

from __future__ import annotations

import difflib
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Literal, Protocol

import numpy as np
from packaging.requirements import Requirement
from packaging.version import Version

from tagrl.rl.rollout import Fragment, rss_bytes

UPDATE_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 25.0, 60.0)
# Trainer.buffer_report() keys -> values of tagrl_buffer_bytes's `layout` label.
BUFFER_LAYOUTS = {"buffer_bytes": "tagrl", "buffer_bytes_full_episode": "full_episode",
                  "paper_layout_bytes": "paper",
                  "paper_layout_bytes_full_episode": "paper_full_episode"}


@dataclass(frozen=True)
class Metric:
    name: str
    kind: Literal["counter", "gauge", "histogram"]
    help: str
    labels: tuple[str, ...] = ()
    buckets: tuple[float, ...] = ()


METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("tagrl_env_steps_total", "counter",
           "Env-steps collected for training (warm-up excluded).", ("group",)),
    Metric("tagrl_warmup_env_steps_total", "counter",
           "Env-steps of the warm-up that puts the groups at their time offsets.", ("group",)),
    Metric("tagrl_fragments_total", "counter",
           "Rollout workers' fragments trained on, counted for each group they hold.",
           ("group",)),
    Metric("tagrl_update_duration_seconds", "histogram",
           "Seconds of one learner update: GAE, batching, epochs x minibatches.", (),
           UPDATE_BUCKETS),
    Metric("tagrl_busy_seconds_total", "counter",
           "Seconds working: rollout workers collecting, learners updating (worker: the "
           "rollout worker, or the learner's rank).", ("role", "worker")),
    Metric("tagrl_idle_seconds_total", "counter",
           "Seconds waiting: rollout workers between fragments, learners for fragments.",
           ("role", "worker")),
    Metric("tagrl_allreduce_seconds_total", "counter",
           "Seconds a data-parallel learner spent in all-reduces of gradients and batch "
           "statistics (ray.num_learners > 1).", ("rank",)),
    Metric("tagrl_policy_version", "gauge",
           "Learner updates so far, the version of the newest weights."),
    Metric("tagrl_policy_lag", "gauge",
           "Versions between the weights that collected the last fragment and the learner's."),
    Metric("tagrl_episode_return", "gauge",
           "Mean return of the last E finished training episodes."),
    Metric("tagrl_episode_found_probability", "gauge",
           "Mean 1 - exp(-R) of the last E finished training episodes."),
    Metric("tagrl_eval_return", "gauge",
           "Mean return of the last evaluation (greedy policy, hidden true target)."),
    Metric("tagrl_eval_found_rate", "gauge",
           "Fraction of the last evaluation's episodes that found the hidden target."),
    Metric("tagrl_eval_time_to_find_steps", "gauge",
           "Mean steps to the first detection in the last evaluation's finding episodes."),
    Metric("tagrl_buffer_bytes", "gauge",
           "Bytes of the learner's rollout (layout=tagrl), of the same for whole episodes "
           "(full_episode, G = 1) and of the paper's formula (paper, paper_full_episode).",
           ("layout",)),
    Metric("tagrl_rss_bytes", "gauge", "Resident set size of a process of the service.",
           ("role", "worker")),
    Metric("tagrl_actor_restarts_total", "counter",
           "Rollout actors restarted after a failure.", ("group",)),
    Metric("tagrl_skipped_updates_total", "counter",
           "Updates skipped because their data, loss or gradients held NaN or infinity."),
)}


def sample_names(metric: Metric) -> set[str]:
    """The sample names of `metric` in an exposition (without an exporter's prefix)."""
    if metric.kind == "histogram":
        return {f"{metric.name}_{part}" for part in ("bucket", "count", "sum")}
    return {metric.name}


DEFINED_SAMPLES = {name: m.name for m in METRICS.values() for name in sample_names(m)}
_SAMPLE = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(?=[{ ])", re.M)


def exported_samples(text: str, prefix: str = "") -> set[str]:
    """The sample names of `prefix` + `tagrl_*` in /metrics text, prefix removed
    (prometheus_client's `_created` samples dropped: they are its own, not ours)."""
    names = {m.group(1) for m in _SAMPLE.finditer(text)}
    return {n.removeprefix(prefix) for n in names
            if n.startswith(prefix + "tagrl_") and not n.endswith("_created")}


def exposition_problems(text: str, prefix: str = "", expected: set[str] = frozenset()
                        ) -> list[str]:
    """One line per tagrl sample in `text` that `METRICS` does not define (with the defined
    name it likely drifted from: an exporter that appends units makes `tagrl_x_1_total`) and
    per family of `expected` (metric names) that has no sample in it."""
    got = exported_samples(text, prefix)
    out = []
    for name in sorted(got - DEFINED_SAMPLES.keys()):
        near = difflib.get_close_matches(name, DEFINED_SAMPLES, n=1, cutoff=0.8)
        hint = f" (defined: {prefix}{near[0]})" if near else ""
        out.append(f"{prefix}{name} is exported, but services/metrics.py defines no such "
                   f"sample{hint}")
    have = {DEFINED_SAMPLES[n] for n in got if n in DEFINED_SAMPLES}
    out += [f"{prefix}{name} is defined, but not exported" for name in sorted(expected - have)]
    return out


EXPORTER, SDK = "opentelemetry-exporter-prometheus", "opentelemetry-sdk"
FIRST_GOOD_EXPORTER = Version("0.46b0")  # its map_unit() leaves unit "1" out of the name


def exporter_problem() -> str | None:
    """Why Ray's metrics agent on this machine would export names other than `METRICS`'s,
    from the installed versions alone (the cause of issue #14), or None."""
    try:
        have = Version(metadata.version(EXPORTER))
        sdk = Version(metadata.version(SDK))
    except metadata.PackageNotFoundError:
        return None  # no OpenTelemetry exporter: Ray exports through its other path
    needs = [Requirement(r) for r in metadata.requires(EXPORTER) or []]
    wanted = next((r.specifier for r in needs if r.name == SDK), None)
    if have < FIRST_GOOD_EXPORTER or (wanted is not None and sdk not in wanted):
        return (f"{EXPORTER} {have} with {SDK} {sdk} makes Ray's agent append units to the "
                f"metric names (tagrl_env_steps_1_total), so the dashboards find nothing; "
                f"install the tested set: pip install -r requirements.lock (make setup)")
    return None


class Sink(Protocol):
    """An exporter's instruments: make one per definition, record with label values."""

    def record(self, metric: Metric, value: float, labels: dict[str, str]) -> None: ...


class RaySink:
    """`ray.util.metrics` instruments (in the driver or any actor of a Ray job).

    Ray's metrics agent drops a gauge series that was not set within two export intervals
    (a value set once, like `tagrl_buffer_bytes`, left the scrape a minute into a run), so a
    daemon thread sets every gauge series's last value again each `refresh_s`."""

    def __init__(self, refresh_s: float | None = None) -> None:
        self._instruments: dict[str, Any] = {}
        self._gauges: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}
        self._lock = threading.Lock()
        self._refresh_s = refresh_s
        self._refresher: threading.Thread | None = None
        self._closed = threading.Event()

    def record(self, metric: Metric, value: float, labels: dict[str, str]) -> None:
        if metric.kind == "counter" and value == 0:
            return  # Ray refuses zero increments; its series starts at the first real one
        with self._lock:
            self._record(metric, value, labels)
            if metric.kind == "gauge":
                self._gauges[metric.name, tuple(sorted(labels.items()))] = value
                if self._refresher is None and not self._closed.is_set():
                    self._refresher = threading.Thread(target=self._refresh, daemon=True,
                                                       name="tagrl-gauge-refresh")
                    self._refresher.start()

    def close(self) -> None:
        """The gauges are no longer re-set: the run is over, and Ray may shut down (left
        running, this thread set a finished run's gauges in every later Ray session of the
        process, and into Ray as the interpreter exited)."""
        self._closed.set()
        if self._refresher is not None:
            self._refresher.join()

    def _refresh(self) -> None:
        import ray

        # Half of Ray's export interval (10 s unless RAY_metrics_report_interval_ms says).
        period = self._refresh_s or max(ray._config.metrics_report_interval_ms(), 1000) / 2e3
        while not self._closed.wait(period):
            with self._lock:
                for (name, labels), value in self._gauges.items():
                    self._record(METRICS[name], value, dict(labels))

    def _record(self, metric: Metric, value: float, labels: dict[str, str]) -> None:
        from ray.util import metrics as ray_metrics

        inst = self._instruments.get(metric.name)
        if inst is None:
            keys = metric.labels or None
            if metric.kind == "counter":
                inst = ray_metrics.Counter(metric.name, metric.help, tag_keys=keys)
            elif metric.kind == "gauge":
                inst = ray_metrics.Gauge(metric.name, metric.help, tag_keys=keys)
            else:
                inst = ray_metrics.Histogram(metric.name, metric.help,
                                             boundaries=list(metric.buckets), tag_keys=keys)
            self._instruments[metric.name] = inst
        tags = labels or None
        if metric.kind == "counter":
            inst.inc(value, tags=tags)
        elif metric.kind == "gauge":
            inst.set(value, tags=tags)
        else:
            inst.observe(value, tags=tags)


class PrometheusSink:
    """`prometheus_client` instruments in a registry of their own, served over HTTP."""

    def __init__(self) -> None:
        import prometheus_client

        self._pc = prometheus_client
        self.registry = prometheus_client.CollectorRegistry()
        self._instruments: dict[str, Any] = {}
        self._server: Any = None

    def record(self, metric: Metric, value: float, labels: dict[str, str]) -> None:
        inst = self._instruments.get(metric.name)
        if inst is None:
            pc, kw = self._pc, {"labelnames": metric.labels, "registry": self.registry}
            if metric.kind == "counter":  # prometheus_client adds the _total itself
                inst = pc.Counter(metric.name.removesuffix("_total"), metric.help, **kw)
            elif metric.kind == "gauge":
                inst = pc.Gauge(metric.name, metric.help, **kw)
            else:
                inst = pc.Histogram(metric.name, metric.help, buckets=metric.buckets, **kw)
            self._instruments[metric.name] = inst
        target = inst.labels(**labels) if labels else inst
        if metric.kind == "counter":
            target.inc(value)
        elif metric.kind == "gauge":
            target.set(value)
        else:
            target.observe(value)

    def serve(self, address: str, port: int) -> Callable[[], None]:
        """Serve /metrics on address:port (OSError if it cannot); returns the stop function."""
        server, thread = self._pc.start_http_server(port, addr=address, registry=self.registry)

        def stop() -> None:
            server.shutdown()
            server.server_close()
            thread.join(timeout=5)

        return stop


class Metrics:
    """Records `METRICS` by name into a sink; a name or label outside the definitions is a
    programming error."""

    def __init__(self, sink: Sink):
        self.sink = sink

    def _record(self, name: str, value: float, labels: dict[str, Any]) -> None:
        metric = METRICS[name]
        if set(labels) != set(metric.labels):
            raise ValueError(f"{name}: labels {sorted(labels)}, defined {list(metric.labels)}")
        self.sink.record(metric, float(value), {k: str(v) for k, v in labels.items()})

    def inc(self, name: str, value: float = 1.0, **labels: Any) -> None:
        self._record(name, value, labels)

    def set(self, name: str, value: float, **labels: Any) -> None:
        self._record(name, value, labels)

    def observe(self, name: str, value: float, **labels: Any) -> None:
        self._record(name, value, labels)


class MetricsObserver:
    """A `tagrl.train.TrainObserver` that turns the loop's events into `METRICS`."""

    def __init__(self, metrics: Metrics):
        self.metrics = metrics

    def on_start(self, trainer: Any) -> None:
        m, sch = self.metrics, trainer.schedule
        self._groups = sch.groups  # [E] group of each env
        self._steps_per_group = sch.steps * sch.envs_per_group
        for key, value in trainer.buffer_report().items():
            m.set("tagrl_buffer_bytes", value, layout=BUFFER_LAYOUTS[key])
        fresh = trainer.counters.updates == 0  # a resumed run's warm-up was counted before
        for group in range(sch.num_groups):
            m.inc("tagrl_actor_restarts_total", 0, group=group)  # the series exists from 0
            m.inc("tagrl_warmup_env_steps_total",
                  sch.offsets[sch.groups == group].sum() if fresh else 0, group=group)
        m.inc("tagrl_skipped_updates_total", 0)
        m.set("tagrl_policy_version", trainer.counters.updates)
        m.set("tagrl_rss_bytes", rss_bytes(), role="learner", worker=0)
        if trainer.learners.size > 1:
            self._reduced = trainer.learner.reduce.seconds
            for rank in range(trainer.learners.size):
                m.inc("tagrl_allreduce_seconds_total", 0, rank=rank)

    def on_update(self, trainer: Any, record: dict, fragment: Fragment, collect_s: float,
                  learn_s: float) -> None:
        m = self.metrics
        for group, steps in enumerate(self._steps_per_group):
            m.inc("tagrl_env_steps_total", steps, group=group)
        for w in fragment.workers:
            for group in np.unique(self._groups[w.env_lo:w.env_hi]):
                m.inc("tagrl_fragments_total", 1, group=group)
            m.inc("tagrl_busy_seconds_total", w.busy_s, role="rollout", worker=w.worker)
            m.inc("tagrl_idle_seconds_total", w.idle_s, role="rollout", worker=w.worker)
            m.set("tagrl_rss_bytes", w.rss_bytes, role="rollout", worker=w.worker)
            if w.worker in fragment.restarted:
                for group in np.unique(self._groups[w.env_lo:w.env_hi]):
                    m.inc("tagrl_actor_restarts_total", 1, group=group)
        if record["skipped"]:
            m.inc("tagrl_skipped_updates_total", 1)
        m.observe("tagrl_update_duration_seconds", learn_s)
        m.inc("tagrl_busy_seconds_total", learn_s, role="learner", worker=0)
        m.inc("tagrl_idle_seconds_total", collect_s, role="learner", worker=0)
        m.set("tagrl_rss_bytes", rss_bytes(), role="learner", worker=0)
        if trainer.learners.size > 1:
            self._learner_group(trainer, collect_s + learn_s)
        m.set("tagrl_policy_version", record["update"])
        m.set("tagrl_policy_lag", record["policy_lag"])
        if record["return"] is not None:
            m.set("tagrl_episode_return", record["return"])
            m.set("tagrl_episode_found_probability", record["found_probability"])

    def _learner_group(self, trainer: Any, cycle_s: float) -> None:
        """The learners of a group: rank 0's all-reduce seconds, the others' reports."""
        m, seconds = self.metrics, trainer.learner.reduce.seconds
        m.inc("tagrl_allreduce_seconds_total", seconds - self._reduced, rank=0)
        self._reduced = seconds
        for peer in trainer.last_update.reports:
            rank = peer["rank"]
            m.inc("tagrl_busy_seconds_total", peer["busy_s"], role="learner", worker=rank)
            m.inc("tagrl_idle_seconds_total", max(0.0, cycle_s - peer["busy_s"]),
                  role="learner", worker=rank)
            m.inc("tagrl_allreduce_seconds_total", peer["allreduce_s"], rank=rank)
            m.set("tagrl_rss_bytes", peer["rss_bytes"], role="learner", worker=rank)

    def on_end(self, trainer: Any, summary: dict) -> None:
        pass


def record_evaluation(m: Metrics, row: dict[str, Any]) -> None:
    """An evaluation's row of eval.jsonl (by the evaluation actor)."""
    m.set("tagrl_eval_return", row["eval_return"])
    m.set("tagrl_eval_found_rate", row["found_rate"])
    if row["mean_time_to_find"] is not None:
        m.set("tagrl_eval_time_to_find_steps", row["mean_time_to_find"])
    m.set("tagrl_rss_bytes", rss_bytes(), role="eval", worker=0)
