"""``benchmarks/ocp_resolve.py``: re-solves paired against one Ipopt instance, each step
checked against a cold solve at its ratios."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import load_script

ROOT = Path(__file__).resolve().parent.parent


def _bench():  # noqa: ANN202 - the benchmark module, loaded from its file
    return load_script(ROOT / "benchmarks" / "ocp_resolve.py")


def test_resolve_table_on_a_short_circuit(tmp_path: Path) -> None:
    out = tmp_path / "resolve.json"
    rc = _bench().main(["--circuits", "fsds_competition_1", "--cars", "paper",
                        "--json", str(out)])
    assert rc == 0
    body = json.loads(out.read_text(encoding="utf-8"))
    assert body["base_options"] == {"fast_resolve": False} and body["main_options"] == {}
    base, main = body["rows"]
    assert (base["variant"], main["variant"]) == ("base", "main")
    for r in (base, main):
        assert r["ok"] and r["first_fast_resolve"] is False
        assert abs(r["step_vs_check"]) <= 1e-4 and abs(r["again_vs_first"]) <= 1e-4
        assert r["step_lap_s"] != r["first_lap_s"]  # the step changed the lap
    assert main["again_fast_resolve"] and main["step_fast_resolve"]
    assert not base["again_fast_resolve"] and not base["step_fast_resolve"]
    for k in ("date", "commit", "load_average_start", "load_average_end"):
        assert k in body
