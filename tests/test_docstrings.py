"""Every public function documents every parameter (in the style of python-control's test).

The public API is what each package exports in ``__all__`` (the model, the solvers and the
engine), and the public methods of the classes it exports. A numpydoc ``Parameters``
section must name each argument (``*args``/``**kwargs`` by their names; ``self``/``cls``
excepted), and a function without arguments needs none.
"""

from __future__ import annotations

import importlib
import inspect
import re

import pytest

PACKAGES = ("hybridlap", "hybridlap.qss", "hybridlap.ocp", "hybridlap.servo",
            "hybridlap.engine")


def _public_callables():
    seen = set()
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            items = []
            if inspect.isclass(obj):
                items.append((f"{pkg}.{name}", obj))
                for mname, m in vars(obj).items():
                    if mname.startswith("_"):  # __init__ is checked with the class
                        continue
                    if isinstance(m, staticmethod | classmethod):
                        m = m.__func__
                    if inspect.isfunction(m):
                        items.append((f"{pkg}.{name}.{mname}", m))
            elif inspect.isfunction(obj):
                items.append((f"{pkg}.{name}", obj))
            for qual, f in items:
                if id(f) not in seen:
                    seen.add(id(f))
                    yield qual, f


def _documented(doc: str) -> set[str]:
    """Return the names a numpydoc Parameters (or Attributes) section documents."""
    names: set[str] = set()
    for section in ("Parameters", "Attributes", "Other Parameters"):
        m = re.search(rf"^\s*{section}\n\s*-+\n(.*?)(?:^\s*\n\s*\w[\w ]*\n\s*-+\n|\Z)", doc,
                      re.S | re.M)
        if not m:
            continue
        for line in m.group(1).splitlines():
            head = re.match(r"^\s{0,8}(\*{0,2}[A-Za-z_][\w, *]*?)\s*(?::|$)", line)
            if head and not line.startswith(" " * 9):
                names |= {n.strip().lstrip("*") for n in head.group(1).split(",")}
    return names


def _arguments(f) -> list[str]:
    try:
        sig = inspect.signature(f)
    except (TypeError, ValueError):
        return []
    return [p for p in sig.parameters if p not in ("self", "cls")]


CASES = sorted(_public_callables(), key=lambda kv: kv[0])


@pytest.mark.parametrize("qual, f", CASES, ids=[q for q, _ in CASES])
def test_every_argument_is_documented(qual, f):
    doc = inspect.getdoc(f) or ""
    assert doc.strip(), f"{qual} has no docstring"
    if inspect.isclass(f):
        f = f.__init__
        if f is object.__init__:
            return
        doc = (inspect.getdoc(CASES_BY_NAME[qual]) or "") + "\n\n" + (inspect.getdoc(f) or "")
    args = _arguments(f)
    if not args:
        return
    missing = [a for a in args if a not in _documented(doc)]
    assert not missing, f"{qual}: undocumented argument(s) {missing}"


CASES_BY_NAME = dict(CASES)


def test_the_check_can_fail():
    def f(a, b):
        """Do a thing.

        Parameters
        ----------
        a : float
            The a.
        """

    assert _documented(inspect.getdoc(f)) == {"a"}
    assert "b" not in _documented(inspect.getdoc(f))
