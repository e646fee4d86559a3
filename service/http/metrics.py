"""Prometheus metrics (``GET /metrics``), written in the text exposition format without a client library.

Two sources: HTTP request counts and latencies, kept in this API process by :class:`HttpMetrics` (fed by
:class:`service.http.middleware.MetricsMiddleware`); and the queue's state (jobs by status, queue depth, live
workers), the solver's figures of finished jobs (solve time, gap at finish, model size) and the webhook
deliveries (by status, attempts by outcome), read from the database at scrape time. Workers record a job's
figures in its row when it finishes, so the figures are the same whichever API process is scraped, include
work done by workers in other processes and on other hosts, and survive restarts; Prometheus derives rates
from the cumulative counts as usual.
"""

from __future__ import annotations

import math
import threading
from collections import defaultdict
from collections.abc import Iterable, Sequence

from service.jobs.store import Histogram, Store

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

SOLVE_BUCKETS: tuple[float, ...] = (0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300)
"""Bounds (seconds) of the solver time histogram."""
GAP_BUCKETS: tuple[float, ...] = (0.0, 0.01, 0.05, 0.1, 0.25, 0.5, 1.0)
"""Bounds of the histogram of the optimality gap at finish (0: proven optimal)."""
MODEL_BUCKETS: tuple[float, ...] = (1e3, 1e4, 1e5, 1e6, 5e6, 1e7)
"""Bounds of the model size histogram (agents x nodes x (horizon + 1), the solver's position table)."""
REQUEST_BUCKETS: tuple[float, ...] = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10)
"""Bounds (seconds) of the request latency histogram."""


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(pairs: Iterable[tuple[str, str]]) -> str:
    inner = ",".join(f'{name}="{_escape(value)}"' for name, value in pairs)
    return "{" + inner + "}" if inner else ""


def _number(value: float) -> str:
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    if float(value).is_integer():
        return str(int(value))
    return repr(float(value))


class HttpMetrics:
    """Request counts and latency histograms by method, route template and status (thread-safe)."""

    def __init__(self, buckets: Sequence[float] = REQUEST_BUCKETS) -> None:
        self._buckets = tuple(buckets)
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str, str], int] = defaultdict(int)
        self._hist: dict[tuple[str, str], list[int]] = {}
        self._sums: dict[tuple[str, str], float] = defaultdict(float)

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        """Record one finished request."""
        with self._lock:
            self._counts[(method, route, str(status))] += 1
            key = (method, route)
            bins = self._hist.setdefault(key, [0] * (len(self._buckets) + 1))
            for i, bound in enumerate(self._buckets):
                if seconds <= bound:
                    bins[i] += 1
            bins[-1] += 1
            self._sums[key] += seconds

    def render(self) -> list[str]:
        """The metrics as exposition-format lines."""
        with self._lock:
            counts = dict(self._counts)
            hist = {k: list(v) for k, v in self._hist.items()}
            sums = dict(self._sums)
        lines = [
            "# HELP catplan_http_requests_total HTTP requests served, by method, route and status.",
            "# TYPE catplan_http_requests_total counter",
        ]
        for (method, route, status), n in sorted(counts.items()):
            labels = _labels([("method", method), ("route", route), ("status", status)])
            lines.append(f"catplan_http_requests_total{labels} {n}")
        lines += [
            "# HELP catplan_http_request_duration_seconds Time to answer HTTP requests, by method and route.",
            "# TYPE catplan_http_request_duration_seconds histogram",
        ]
        for (method, route), bins in sorted(hist.items()):
            base = [("method", method), ("route", route)]
            for bound, n in zip((*self._buckets, math.inf), bins, strict=True):
                labels = _labels([*base, ("le", _number(bound))])
                lines.append(f"catplan_http_request_duration_seconds_bucket{labels} {n}")
            lines.append(
                f"catplan_http_request_duration_seconds_sum{_labels(base)} {_number(sums[(method, route)])}"
            )
            lines.append(f"catplan_http_request_duration_seconds_count{_labels(base)} {bins[-1]}")
        return lines


def _histogram_lines(name: str, help_text: str, hist: Histogram) -> list[str]:
    lines = [f"# HELP {name} {help_text}", f"# TYPE {name} histogram"]
    for bound, n in zip(hist.bounds, hist.cumulative, strict=True):
        lines.append(f"{name}_bucket{_labels([('le', _number(bound))])} {n}")
    lines.append(f'{name}_bucket{{le="+Inf"}} {hist.count}')
    lines.append(f"{name}_sum {_number(hist.total)}")
    lines.append(f"{name}_count {hist.count}")
    return lines


def render(store: Store, http: HttpMetrics, worker_window_s: float) -> str:
    """The whole ``/metrics`` page: queue state from the database, then this process's HTTP metrics."""
    counts = store.counts()
    lines = ["# HELP catplan_jobs Jobs in the store, by status.", "# TYPE catplan_jobs gauge"]
    for status, n in counts.items():
        lines.append(f"catplan_jobs{_labels([('status', status)])} {n}")
    lines += [
        "# HELP catplan_queue_depth Jobs waiting for a worker.",
        "# TYPE catplan_queue_depth gauge",
        f"catplan_queue_depth {counts['queued']}",
        "# HELP catplan_workers_alive Workers that sent a heartbeat recently.",
        "# TYPE catplan_workers_alive gauge",
        f"catplan_workers_alive {store.live_workers(worker_window_s)}",
    ]
    lines += _histogram_lines(
        "catplan_solve_seconds",
        "Solver wall time of finished jobs (final attempt).",
        store.solve_time_histogram(SOLVE_BUCKETS),
    )
    lines += _histogram_lines(
        "catplan_solve_gap",
        "Optimality gap of finished jobs' plans, (bound - objective) / max(1, |objective|).",
        store.gap_histogram(GAP_BUCKETS),
    )
    lines += _histogram_lines(
        "catplan_model_cells",
        "Model size of finished jobs: agents x nodes x (horizon + 1).",
        store.model_size_histogram(MODEL_BUCKETS),
    )
    lines += [
        "# HELP catplan_webhook_deliveries Webhook deliveries, by status.",
        "# TYPE catplan_webhook_deliveries gauge",
    ]
    for status, n in store.webhook_counts().items():
        lines.append(f"catplan_webhook_deliveries{_labels([('status', status)])} {n}")
    lines += [
        "# HELP catplan_webhook_attempts_total Webhook attempts, by outcome (ok, http_error, error).",
        "# TYPE catplan_webhook_attempts_total counter",
    ]
    for outcome, n in store.webhook_attempt_counts().items():
        lines.append(f"catplan_webhook_attempts_total{_labels([('outcome', outcome)])} {n}")
    lines += http.render()
    return "\n".join(lines) + "\n"
