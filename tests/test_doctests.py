"""The examples in the docstrings of the library and the study engine run and print what they show.

Each module is imported under its installed name (``ocrl.<folder>.<module>``), as a user would,
and its examples run with :mod:`doctest`; a module whose docstrings hold no example is skipped.
"""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Folders whose docstring examples are part of the documentation (installed name -> folder).
FOLDERS = {
    "ocrl": "ocrl",
    "ocrl.models": "models",
    "ocrl.ocp": "ocp",
    "ocrl.estimation": "estimation",
    "ocrl.learning": "learning",
    "ocrl.benchmarks.engine": "benchmarks/engine",
}


def _modules_with_examples() -> list[str]:
    out = []
    for name, folder in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            if ">>>" not in path.read_text():
                continue
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out.append(".".join([name, *parts]))
    return out


MODULES = _modules_with_examples()


def test_the_library_has_examples():
    assert len(MODULES) >= 10


@pytest.mark.parametrize("module", MODULES)
def test_docstring_examples_run(module):
    mod = importlib.import_module(module)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in finder.find(mod, module) if t.examples]
    assert tests, f"{module} has '>>>' in its source but no example doctest finds"
    for t in tests:
        runner.run(t)
    res = runner.summarize(verbose=False)
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples of {module} failed (output above)"


BARE = ("models", "ocp", "estimation", "learning", "benchmarks")


@pytest.mark.parametrize("module", MODULES)
def test_examples_import_the_installed_names(module):
    """An example a user copies imports ``ocrl.<folder>``, never the bare folder (which works
    here only because the tests run from the checkout)."""
    mod = importlib.import_module(module)
    bad = [ex.source.strip() for t in doctest.DocTestFinder().find(mod, module) for ex in t.examples
           if any(ex.source.lstrip().startswith((f"from {b}.", f"from {b} ", f"import {b}")) for b in BARE)]
    assert not bad, f"{module}: examples import bare folder names: {bad}"
