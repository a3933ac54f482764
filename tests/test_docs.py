"""The documentation says what the software does and what was measured, with the command that
measured it: ``docs/results.md`` is exactly what ``docs/make_results.py`` renders from the recorded
outputs, every recorded command exists, and no text tells the story of its own development."""

from __future__ import annotations

import json
import pathlib
import re

import pytest

from conftest import ROOT, load_script


def _make_results():
    return load_script("docs/make_results.py")


def test_results_page_is_rendered_from_the_recorded_outputs():
    make_results = _make_results()
    assert (ROOT / "docs" / "results.md").read_text() == make_results.render()


def test_every_section_was_run_with_its_commands_and_they_exist():
    from agents.cli import build_parser

    make_results = _make_results()
    subcommands = set(build_parser()._subparsers._group_actions[0].choices)
    for name, (_, commands, keep, figures) in make_results.SECTIONS.items():
        meta = json.loads((ROOT / "docs" / "results" / name / "run.json").read_text())
        assert meta["commands"] == [" ".join(make_results._shown(p) for p in argv) for argv in commands], name
        assert re.fullmatch(r"\d{4}-\d\d-\d\d", meta["date"]) and "cores" in meta["machine"]
        for argv in commands:
            if argv[0] == "slam-gym":
                assert argv[1] in subcommands, argv
            else:
                assert (ROOT / make_results._shown(argv[1])).is_file(), argv
        for rel in keep:
            assert (ROOT / "docs" / "results" / name / pathlib.Path(rel).name).is_file()
        for dest in figures.values():
            assert (ROOT / "docs" / dest).stat().st_size > 1000


def test_readme_introduces_and_links_but_holds_no_results():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) <= 8 * 1024
    assert "docs/results.md" in text and "CHANGELOG.md" in text
    assert "pip install torch==2.13.0 && pip install -e \".[test]\" && python -m pytest -q" in text
    assert "+-" not in text  # result tables (mean +- SD) live in docs/results.md


# Phrases of development history, written with a character class each so that this pattern is
# not itself such a phrase.
NARRATIVE = re.compile(
    r"l[a]st session|th[i]s session|l[a]st time|b[e]fore these changes|my (diagnostic|battery|script|A/B)|"
    r"\(was[:\s]|used to (be|stay)|at the start of this|no such document|SPEC \d", re.IGNORECASE)


@pytest.mark.parametrize("folder", ["slam_gym", "agents", "tests", "benchmarks", "docs", "notebooks"])
def test_no_text_tells_the_story_of_its_development(folder):
    hits = []
    for path in sorted((ROOT / folder).rglob("*")):
        if path.suffix not in (".py", ".md", ".ipynb") or path == pathlib.Path(__file__):
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if NARRATIVE.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    readme = (ROOT / "README.md").read_text()
    if folder == "docs":
        hits += [f"README.md: {m.group(0)}" for m in NARRATIVE.finditer(readme)]
    assert not hits, "\n".join(hits)
