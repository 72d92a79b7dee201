"""The documents' figures hold (issue 26): every cheap figure of ``benchmarks/figures.py`` (designs, closed
forms, the linear model's runs) is recomputed and must appear in its document exactly as printed, so a figure
that drifts, or a document edited away from what the code gives, fails here. The costly figures (rigid-body
flights, the flight logs) are checked by ``python benchmarks/figures.py --check``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location("figures", REPO / "benchmarks" / "figures.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["figures"] = module  # dataclasses and functools.cache look the module up by name
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop("figures", None)


def test_every_cheap_figure_is_in_its_document_as_printed(figures):
    checked: dict[str, int] = {}
    missing = []
    texts = {}
    for document, figure in figures.rendered(only_cheap=True):
        texts.setdefault(document, figures.document_text(document))
        checked[document] = checked.get(document, 0) + 1
        if figure not in texts[document]:
            missing.append(f"{document}: {figure}")
    assert not missing, "figures that differ from their document (python benchmarks/figures.py):\n" + "\n".join(missing)
    # The cheap subset reaches every document it serves.
    assert set(checked) == {"README.md", "docs/reference.md", "docs/thrust_allocation.md", "docs/environment.md"}
    assert sum(checked.values()) >= 40


def test_every_row_names_an_existing_document_and_has_a_figure(figures):
    for document, text, source in figures.FIGURES:
        assert (REPO / document).is_file(), document
        assert "{" in text and callable(source), text


def test_the_formats_print_as_the_documents_do(figures):
    fmt = figures.FORMAT.format
    assert fmt("{:.2m} {:.3m} {:.1m}", 1.92e-8, 834909.168, 2.357e-4) == "1.92e-8 8.349e5 2.4e-4"
    assert fmt("{:.2p} {:.2p} {:.3p}", 0.00213, 0.0536, 1.234) == "0.0021 0.054 1.23"


def test_costly_sources_are_left_out_of_the_cheap_run(figures):
    @figures.costly
    def expensive():
        raise AssertionError("a costly source ran in the cheap subset")

    assert figures.render("{}", expensive, only_cheap=True) is None
    assert figures.render("{}", lambda: (expensive()[0],), only_cheap=True) is None
