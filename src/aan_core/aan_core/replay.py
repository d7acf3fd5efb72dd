"""A recorded interaction torque as a patient profile: from an MCAP bag or a CSV file.

A session recorded from one (emulated or real) patient can drive a new controller: the patient
emulator (and the offline runner) plays the recorded joint torque back at the recorded stamps,
sample-and-hold, zero outside the recording's span. No rclpy: MCAP is read with the ``mcap``
library (``mcap.reader.make_reader``) and ``mcap-ros2-support``'s CDR decoder
(``mcap_ros2.decoder.DecoderFactory``).

CSV: a header row; time from ``header.stamp.sec`` + ``header.stamp.nanosec`` (what
``./rehab bag export`` writes) or ``time_s``; the torque from ``effort[0]``, ``effort[1]`` or
``tau1``, ``tau2`` (N·m).
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import params as P
from .ticks import seconds_to_ns, stamp_ns

DEFAULT_TOPIC = P.default("patient.replay.topic")


@dataclass(frozen=True)
class Recording:
    """``t_ns``: (n,) int64 stamps, increasing; ``tau``: (n, 2) joint torques, N·m."""

    t_ns: np.ndarray
    tau: np.ndarray
    source: str

    def at(self, t_ns: int) -> tuple:
        """The torque held at ``t_ns`` (the last sample at or before it; zero outside the span)."""
        if len(self.t_ns) == 0 or t_ns < self.t_ns[0] or t_ns > self.t_ns[-1]:
            return (0.0, 0.0)
        k = int(np.searchsorted(self.t_ns, t_ns, side="right")) - 1
        return (float(self.tau[k, 0]), float(self.tau[k, 1]))


def _check(t_ns, tau, source) -> Recording:
    t = np.asarray(t_ns, dtype=np.int64)
    x = np.asarray(tau, dtype=float).reshape(-1, 2)
    if len(t) == 0:
        raise ValueError(f"{source}: no interaction-torque samples")
    if not np.all(np.isfinite(x)):
        bad = int(np.argwhere(~np.isfinite(x))[0, 0])
        raise ValueError(f"{source}: sample {bad} holds a non-finite torque")
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    if np.any(np.diff(t) == 0):
        raise ValueError(f"{source}: two samples share a stamp")
    return Recording(t, x, source)


def match_topic(recorded, name: str, namespace: str | None = None) -> str | None:
    """The recorded topic meant by ``name``: exact if absolute (``/x``); if relative, in
    ``namespace`` when given, else ``/name`` or the one topic ending in ``/name``. None if there is
    none; ValueError if it is recorded in several namespaces."""
    names = set(recorded)
    if name.startswith("/"):
        return name if name in names else None
    if namespace is not None:
        full = namespace.rstrip("/") + "/" + name
        return full if full in names else None
    if "/" + name in names:
        return "/" + name
    hits = sorted(t for t in names if t.endswith("/" + name))
    if len(hits) > 1:
        raise ValueError(f"topic {name!r} is recorded in several namespaces ({', '.join(hits)})")
    return hits[0] if hits else None


def _from_mcap(path: str, topic: str) -> Recording:
    # Imported here, not at the top: only a replay of a bag reads MCAP, and every process of the graph
    # (a deployed controller too) imports this module through the scenario.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            summary = reader.get_summary()
        except Exception as e:   # the mcap reader raises several types on a cut-off file
            raise ValueError(f"{path} is not a complete MCAP file ({e}); ./rehab bag recover it first") from None
        if summary is None:
            raise ValueError(f"{path} has no MCAP summary; ./rehab bag recover it first")
        names = {c.topic for c in summary.channels.values()}
        try:
            chosen = match_topic(names, topic)
        except ValueError as e:
            raise ValueError(f"{path}: {e}; give the full name in patient.replay.topic") from None
        if chosen is None:
            raise ValueError(f"{path}: no topic {topic!r} (topics: {', '.join(sorted(names)) or 'none'})")
        t, tau = [], []
        for _, _, _, m in reader.iter_decoded_messages(topics=[chosen], log_time_order=False):
            if len(m.effort) != 2:
                raise ValueError(f"{path}: {chosen} has {len(m.effort)} efforts, expected 2")
            t.append(stamp_ns(m.header.stamp.sec, m.header.stamp.nanosec))
            tau.append(tuple(m.effort))
    return _check(t, tau, f"{path}:{chosen}")


def _from_csv(path: str) -> Recording:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    cols = rows[0].keys()
    if {"header.stamp.sec", "header.stamp.nanosec"} <= cols:
        t = [stamp_ns(int(r["header.stamp.sec"]), int(r["header.stamp.nanosec"])) for r in rows]
    elif "time_s" in cols:
        t = [seconds_to_ns(float(r["time_s"])) for r in rows]
    else:
        raise ValueError(f"{path}: no time column (header.stamp.sec + header.stamp.nanosec, or time_s)")
    for a, b in (("effort[0]", "effort[1]"), ("tau1", "tau2")):
        if {a, b} <= cols:
            try:
                tau = [(float(r[a]), float(r[b])) for r in rows]
            except ValueError as e:
                raise ValueError(f"{path}: {e}") from None
            return _check(t, tau, path)
    raise ValueError(f"{path}: no torque columns (effort[0], effort[1] or tau1, tau2)")


@lru_cache(maxsize=8)
def _load(path: str, topic: str, mtime_ns: int) -> Recording:
    if path.endswith(".csv"):
        return _from_csv(path)
    return _from_mcap(path, topic)


def load(path: str, topic: str = DEFAULT_TOPIC) -> Recording:
    """The recording in ``path`` (``.mcap`` bag: topic ``topic``; ``.csv``); ValueError says why not."""
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError as e:
        raise ValueError(f"cannot read {path!r}: {e.strerror}") from None
    return _load(os.path.abspath(path), topic, mtime)
