"""Shared fixtures: the paper's car and small exact tracks (circle, oval, straight)."""

from __future__ import annotations

import importlib.util
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import hybridlap
from hybridlap import Track

_CACHE_ENV = "HYBRIDLAP_CACHE_DIR"
_saved_env: dict[str, str | None] = {}


def pytest_configure(config):
    """Keep the tests out of the user's disk cache (:mod:`hybridlap.diskcache`)."""
    _saved_env[_CACHE_ENV] = os.environ.get(_CACHE_ENV)
    os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="hybridlap_test_cache_")


def pytest_unconfigure(config):
    own = os.environ.get(_CACHE_ENV)
    if own and Path(own).name.startswith("hybridlap_test_cache_"):
        shutil.rmtree(own, ignore_errors=True)
    old = _saved_env.get(_CACHE_ENV)
    if old is None:
        os.environ.pop(_CACHE_ENV, None)
    else:
        os.environ[_CACHE_ENV] = old


def load_script(path: Path) -> ModuleType:
    """Import a script that is not in a package (a benchmark, a generator) from its file.

    It is registered in ``sys.modules`` under its stem (dataclasses look their module up).
    """
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod


def circle(radius: float = 20.0, ds: float = 0.5, width: float = 3.0,
           name: str = "circle") -> Track:
    """A closed circle of ``radius`` (m), turning left, with half width ``width`` (m)."""
    length = 2.0 * math.pi * radius
    n = max(8, int(round(length / ds)))
    s = np.linspace(0.0, length, n, endpoint=False)
    return Track.from_curvature(s, np.full(n, 1.0 / radius), width, width, closed=True,
                                name=name, source=f"<{name} R={radius:g} m>", length=length)


def oval(straight: float = 60.0, radius: float = 15.0, ds: float = 0.5, width: float = 3.0,
         name: str = "oval") -> Track:
    """A closed stadium: two straights of ``straight`` (m) joined by half circles (m)."""
    half = math.pi * radius
    length = 2.0 * (straight + half)
    n = max(16, int(round(length / ds)))
    s = np.linspace(0.0, length, n, endpoint=False)
    u = np.mod(s, straight + half)
    kappa = np.where(u < straight, 0.0, 1.0 / radius)
    return Track.from_curvature(s, kappa, width, width, closed=True, name=name,
                                source=f"<{name}>", length=length)


def straight(length: float = 75.0, ds: float = 0.5, width: float = 1.5,
             name: str = "straight") -> Track:
    """An open straight of ``length`` (m)."""
    n = int(round(length / ds)) + 1
    s = np.linspace(0.0, length, n)
    return Track.from_curvature(s, np.zeros(n), width, width, closed=False, name=name,
                                source=f"<{name}>", length=length)


@pytest.fixture
def paper() -> hybridlap.Vehicle:
    """The paper's hybrid car as bundled (``vehicles/paper.toml``)."""
    return hybridlap.load_vehicle("paper")


@pytest.fixture
def circle_track():
    """Factory ``circle_track(radius=20.0, ds=0.5, width=3.0)`` -> closed circle Track."""
    return circle


@pytest.fixture
def oval_track():
    """Factory ``oval_track(straight=60.0, radius=15.0, ds=0.5)`` -> closed stadium Track."""
    return oval


@pytest.fixture
def straight_track():
    """Factory ``straight_track(length=75.0, ds=0.5)`` -> open straight Track."""
    return straight
