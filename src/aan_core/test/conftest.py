"""Shared fixtures of the aan_core unit tests.

A full 4-trial run is the slowest step of these tests (40,004 ticks), so every (scenario, options)
run is simulated once per session and shared by the test modules through :func:`run`.
"""
from __future__ import annotations

import pathlib
import sys

import pytest

try:  # `./rehab test` puts the colcon install on PYTHONPATH; a bare `python -m pytest` does not.
    import aan_core  # noqa: F401
except ImportError:  # pragma: no cover - depends on the environment
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from aan_core import offline, scenario  # noqa: E402

_CACHE: dict = {}


def _freeze(d):
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in (d or {}).items()))


def cached_run(name: str, overrides: dict | None = None, **kw) -> offline.Result:
    """``offline.simulate(scenario.load(name, overrides), **kw)``, memoised for the session."""
    key = (name, _freeze(overrides), _freeze(kw))
    if key not in _CACHE:
        _CACHE[key] = offline.simulate(scenario.load(name, overrides), **kw)
    return _CACHE[key]


@pytest.fixture(scope="session")
def run():
    return cached_run
