"""Import-time weight: qss never loads the OCP or CasADi; hybridlap and the CLI stay light.

The static layer check over every import statement is in ``test_layers.py``.
"""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)


def _absent(module: str, heavy: tuple[str, ...]) -> str:
    return (f"import sys, {module}\n"
            f"bad = [m for m in {heavy!r} if m in sys.modules]\n"
            "assert not bad, bad\n")


def test_qss_does_not_import_ocp():
    r = _run(_absent("hybridlap.qss", ("hybridlap.ocp", "casadi")))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("module", ["hybridlap", "hybridlap.physics", "hybridlap.cli"])
def test_hybridlap_does_not_import_casadi_or_matplotlib(module):
    r = _run(_absent(module, ("casadi", "matplotlib", "hybridlap.ocp", "hybridlap.qss")))
    assert r.returncode == 0, r.stderr


def test_the_check_itself_can_fail():
    # guard against a vacuous check: importing casadi is seen
    pytest.importorskip("casadi")
    r = _run(_absent("casadi", ("casadi",)))
    assert r.returncode != 0
