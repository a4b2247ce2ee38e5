"""The documentation site: it builds without a warning, and every example in it runs.

The docstring examples of the package run as doctests through pytest's ``--doctest-modules``
(``pyproject.toml``); the examples written in the Markdown pages under ``docs/`` run here.
"""

from __future__ import annotations

import doctest
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PACKAGE = ROOT / "hybrid_torchrl"

PAGES_WITH_EXAMPLES = sorted(
    path.relative_to(DOCS).as_posix()
    for path in DOCS.rglob("*.md")
    if "_build" not in path.parts and ">>> " in path.read_text()
)

SKIPPED_EXAMPLES: set[str] = set()
"""The only modules whose docstring examples may carry ``+SKIP``, each with its reason in a
comment (none now: TORCS is installed by the test command, so its env's example runs too)."""


def sphinx_build(source: Path, out: Path) -> subprocess.CompletedProcess[str]:
    """Builds the HTML site of ``source`` into ``out`` with every warning an error."""
    return subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
        + ["-d", str(out / "doctrees"), str(source), str(out / "html")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=240,
    )


def test_the_docs_build_with_warnings_as_errors(tmp_path):
    result = sphinx_build(DOCS, tmp_path)
    assert result.returncode == 0, f"sphinx failed:\n{result.stderr}\n{result.stdout}"
    html = tmp_path / "html"
    for page in ("index", "quickstart", "architecture", "components/distill_mix", "results"):
        assert (html / f"{page}.html").is_file(), page
    # autodoc found the losses and kept their maths.
    distill = (html / "components" / "distill_mix.html").read_text()
    assert "hybrid_torchrl.objectives.DistillMixLoss" in distill
    assert r"\mathcal{L}_{mix}" in distill


def test_examples_in_the_pages_exist():
    assert {"quickstart.md", "dataset_format.md", "run_folder.md"} <= set(PAGES_WITH_EXAMPLES)


@pytest.mark.parametrize("page", PAGES_WITH_EXAMPLES)
def test_the_examples_of_a_page_run(page, capsys):
    result = doctest.testfile(
        str(DOCS / page), module_relative=False, optionflags=doctest.ELLIPSIS, report=True
    )
    report = capsys.readouterr().out
    assert result.attempted > 0
    assert result.failed == 0, report


def test_only_the_listed_docstring_examples_are_skipped():
    skipping = {
        path.relative_to(PACKAGE).as_posix()
        for path in PACKAGE.rglob("*.py")
        if re.search(r"doctest:\s*\+SKIP", path.read_text())
    }
    assert skipping == SKIPPED_EXAMPLES, (
        "a docstring example that cannot run says why in the line above it and is listed in "
        "SKIPPED_EXAMPLES; every other one runs"
    )
