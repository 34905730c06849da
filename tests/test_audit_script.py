"""The bad-input audit script (benchmarks/bad_input_audit.py) stays runnable."""

from pathlib import Path

from conftest import load_script

ROOT = Path(__file__).resolve().parent.parent


def _audit():
    return load_script(ROOT / "benchmarks" / "bad_input_audit.py")


def test_cases_build_from_the_bundled_files(tmp_path):
    mod = _audit()
    cases = mod._cases(tmp_path)  # raises if a template edit no longer applies
    kinds = {c.kind for c in cases}
    assert {"vehicle file", "--set", "TUM", "FS", "segments", "GPS", "logged", "GPX",
            "batch job", "CLI options"} <= kinds
    assert len(cases) > 100


def test_classification():
    mod = _audit()
    err = mod.Case("k", "n", [])
    ok = mod.Case("k", "n", [], check=lambda out: None if "lap" in out else "no lap")
    assert mod._classify(err, None, "", "")[0] == "hang"
    assert mod._classify(err, 1, "", "Traceback (most recent call last):\n  x\nE: y")[0] \
        == "traceback"
    assert mod._classify(err, 2, "", "hybridlap: error: f.toml: line 3: mass ...")[0] \
        == "error"
    assert mod._classify(err, 0, "a lap", "")[0] == "silent"
    assert mod._classify(err, 2, "", "\n".join(["x"] * 5))[0] == "traceback"
    assert mod._classify(ok, 0, "a lap", "")[0] == "valid"
    assert mod._classify(ok, 0, "nothing", "")[0] == "silent"
    assert mod._classify(ok, 2, "", "error")[0] == "silent"


def test_figure_eight_is_twice_a_lobe():
    text, length = _audit()._figure_eight_gps()
    assert len(text.splitlines()) == 720 and 480 < length < 500
