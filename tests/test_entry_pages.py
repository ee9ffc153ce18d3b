"""The pages a new user reads first: no project history on them, and each figure stated once."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENTRY_PAGES = ["README.md", "docs/index.md", "docs/getting-started.md", "docs/concepts.md", "docs/solving.md",
               "docs/library.md"]
# Issue numbers, dates, machine names, and the maintainers' shared folder, which a user's clone lacks.
HISTORY = re.compile(r"issue [0-9]|20[0-9]{2}-[0-9]{2}-[0-9]{2}|EPYC|Xeon|\.\./shared")


@pytest.mark.parametrize("page", ENTRY_PAGES)
def test_an_entry_page_carries_no_history(page):
    lines = (ROOT / page).read_text().splitlines()
    found = [f"{page}:{k}: {line}" for k, line in enumerate(lines, 1) if HISTORY.search(line)]
    assert not found, "\n".join(found)


def test_the_history_pattern_finds_what_it_should():
    for text in ("see issue 31", "(2026-12-24, on the 2-core AMD EPYC)", "`../shared/bench/cem.py`", "a Xeon"):
        assert HISTORY.search(text), text
    assert not HISTORY.search("issues of a model, 20k steps, 2 cores")


def _blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)


def test_the_readme_shows_the_quickstart_output_that_getting_started_includes():
    # docs/quickstart_output.txt is the one source: getting-started includes it, the README
    # (which GitHub renders without includes) carries a copy that must match it.
    output = (ROOT / "docs" / "quickstart_output.txt").read_text()
    assert "{literalinclude} quickstart_output.txt" in (ROOT / "docs" / "getting-started.md").read_text()
    readme = (ROOT / "README.md").read_text()
    assert output in _blocks(readme, "text")
    assert "halfcheetah-running" in output and "wall time:" in output


def test_getting_started_gives_the_readme_commands():
    readme = _blocks((ROOT / "README.md").read_text(), "bash")[0]
    assert readme in _blocks((ROOT / "docs" / "getting-started.md").read_text(), "bash")
    assert len(readme.splitlines()) == 2 and "bmbrl run quickstart" in readme and "pytest" in readme
