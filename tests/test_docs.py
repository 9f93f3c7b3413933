"""The documentation keeps working: the README's Python examples run, and every internal link
in README.md and docs/*.md points at something in the repository (docs/test-suite.md)."""

import json
import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^[ \t]*(```|~~~)[^\n]*\n.*?^[ \t]*\1[ \t]*$", re.MULTILINE | re.DOTALL)
PYTHON_BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"`+[^`\n]*`+")
HTML_COMMENT = re.compile(r"<!--.*?-->", re.DOTALL)
# [text](target) and ![alt](target), with an optional "title"; the text holds no ']'
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.MULTILINE)
HTML_ID = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"", re.IGNORECASE)


def python_blocks(path: Path) -> list[str]:
    return PYTHON_BLOCK.findall(path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("index", range(len(python_blocks(README))))
def test_readme_python_block_runs(index):
    """Each ```python block of the README runs as it is, in a fresh namespace."""
    code = python_blocks(README)[index]
    namespace = {"__name__": f"readme_block_{index}"}
    exec(compile(code, f"README.md, python block {index}", "exec"), namespace)


def test_readme_has_python_example():
    assert python_blocks(README), "the README should carry at least one runnable example"


def _prose(text: str) -> str:
    """The page without fenced code, inline code and HTML comments (links there are not links)."""
    return INLINE_CODE.sub("", FENCE.sub("", HTML_COMMENT.sub("", text)))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup dropped, lower case, punctuation removed (letters,
    digits, '-' and '_' kept), spaces as '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").lower()
    out = []
    for ch in text:
        cat = unicodedata.category(ch)
        if ch in "-_" or cat[0] in "LN" or cat == "Mn":
            out.append(ch)
        elif ch == " ":
            out.append("-")
    return "".join(out)


def anchors(path: Path) -> set[str]:
    """Every anchor a Markdown page offers: its headings' slugs (repeats numbered as GitHub
    does) and explicit <a name/id> tags."""
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    found = set()
    for heading in HEADING.findall(text):
        base = slug(heading)
        n = seen.get(base, 0)
        found.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    found.update(HTML_ID.findall(text))
    return found


def internal_links(path: Path) -> list[str]:
    targets = LINK.findall(_prose(path.read_text(encoding="utf-8")))
    external = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")  # http:, https:, mailto:
    return [t for t in targets if not external.match(t)]


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    path, root = path.resolve(), root.resolve()
    bad = []
    for target in internal_links(path):
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.is_relative_to(root):
            bad.append(f"{target} (outside the repository)")
            continue
        if not dest.exists():
            bad.append(f"{target} (no such file)")
            continue
        if anchor and dest.suffix == ".md" and anchor.lower() not in anchors(dest):
            bad.append(f"{target} (no heading with anchor #{anchor} in {dest.name})")
    return bad


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_internal_links_resolve(page):
    """Every relative link (and its #anchor) points at a file of the repository; http(s)
    links are not followed."""
    bad = broken_links(page)
    assert not bad, f"{page.relative_to(ROOT)}: broken links:\n  " + "\n  ".join(bad)


def test_slug_matches_github():
    assert slug("`paper` on a GPU") == "paper-on-a-gpu"
    assert slug("5.4 Calibration: the experts must have the paper's strength [decision]") == (
        "54-calibration-the-experts-must-have-the-papers-strength-decision"
    )
    assert slug("Seeds as a batch axis (`darl bench train --seeds`, 2026-12-17)") == (
        "seeds-as-a-batch-axis-darl-bench-train---seeds-2026-12-17"
    )


def test_link_finder_skips_code_and_external_links(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "# Top\n\n[here](#top) [web](https://example.org) `[code](nowhere.md)`\n\n"
        "```bash\n[fenced](nowhere.md)\n```\n\n[missing](nowhere.md) [bad anchor](#nope)\n",
        encoding="utf-8",
    )
    assert internal_links(page) == ["#top", "nowhere.md", "#nope"]
    assert broken_links(page, root=tmp_path) == [
        "nowhere.md (no such file)",
        "#nope (no heading with anchor #nope in page.md)",
    ]


def test_readme_front_page():
    """The README stays a front page: short, with its Table 1 markers and a small image."""
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 260
    assert "<!-- TABLE1 -->" in text and "<!-- /TABLE1 -->" in text
    images = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text)
    assert images, "the README shows one image made by darl"
    for image in images:
        assert (ROOT / image).stat().st_size < 300_000, image


def test_citation_version_matches_package():
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    version = re.search(r'^version\s*=\s*"([^"]+)"', pyproject, re.MULTILINE).group(1)
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert re.search(rf"^version:\s*{re.escape(version)}\s*$", cff, re.MULTILINE)
    assert "2409.17443" in cff


def test_readme_table1_is_written_from_the_data_file(tmp_path):
    """The README's Table 1 block is exactly what darl.reproduce.pages renders from
    docs/data/results.json (rewrite it with `python -m darl.reproduce.pages`); one changed
    digit in either fails."""
    from darl.reproduce import pages

    results = ROOT / "docs" / "data" / "results.json"
    text = README.read_text(encoding="utf-8")
    assert pages.readme_block(text) == pages.readme_table1(json.loads(results.read_text()))
    # the check is live: a changed digit is caught, and update_readme restores the block
    bad = text.replace("| 48.5 |", "| 48.6 |", 1)
    assert bad != text
    (tmp_path / "docs" / "data").mkdir(parents=True)
    (tmp_path / "README.md").write_text(bad, encoding="utf-8")
    (tmp_path / "docs" / "data" / "results.json").write_text(results.read_text())
    assert pages.readme_block(bad) != pages.readme_table1(json.loads(results.read_text()))
    assert pages.update_readme(tmp_path / "README.md", tmp_path / "docs/data/results.json")
    assert (tmp_path / "README.md").read_text(encoding="utf-8") == text


def test_readme_sentences_with_numbers_are_written_from_the_data_file():
    """The README's first-screen claim and its findings list are the blocks that
    darl.reproduce.pagetext renders from docs/data/results.json; a changed digit in either
    is caught."""
    from darl.reproduce import pages

    text = README.read_text(encoding="utf-8")
    data = json.loads((ROOT / "docs" / "data" / "results.json").read_text())
    assert pages.page_blocks(text) == ["TABLE1", "CLAIM", "FINDINGS", "NOTE"]
    for name in ("CLAIM", "FINDINGS", "NOTE"):
        block = pages.block(text, name)
        assert block == pages.BLOCKS[name](data), name
        digit = next(c for c in block if c.isdigit() and c != "9")
        bad = block.replace(digit, "9", 1)
        assert pages.block(text.replace(block, bad, 1), name) != pages.BLOCKS[name](data)
    head = text.split("## Quick start", 1)[0]
    assert "<!-- CLAIM -->" in head  # the paper's claim and what darl measured: first screen


def test_results_page_tables_are_written_from_the_data_file(tmp_path):
    """docs/results.md's Table 1, per-seed and pair blocks are what darl.reproduce.pages
    renders from docs/data/results.json; a changed digit makes them disagree."""
    from darl.reproduce import pages

    page, results = ROOT / "docs" / "results.md", ROOT / "docs" / "data" / "results.json"
    text, data = page.read_text(), json.loads(results.read_text())
    assert pages.page_blocks(text) == [
        "TABLE1",
        "SEEDS",
        "PAIRS",
        "BEYOND",
        "CROSSPLAY",
        "SETUP",
        "FINDINGS",
    ]
    for name in pages.page_blocks(text):
        assert pages.block(text, name) == pages.BLOCKS[name](data), name
    assert pages.block(text, "TABLE1") == pages.readme_block((ROOT / "README.md").read_text())
    seeds = pages.block(text, "SEEDS")
    darl = next(line for line in seeds.splitlines() if line.startswith("| DARL |"))
    cell = darl.split(" | ")[1]  # DARL's success per seed
    digit = next(c for c in cell if c.isdigit() and c != "9")
    bad = text.replace(seeds, seeds.replace(darl, darl.replace(cell, cell.replace(digit, "9", 1))))
    assert bad != text
    (tmp_path / "docs" / "data").mkdir(parents=True)
    (tmp_path / "docs" / "results.md").write_text(bad)
    (tmp_path / "docs" / "data" / "results.json").write_text(results.read_text())
    assert pages.block(bad, "SEEDS") != pages.results_seeds(data)
    assert pages.update_blocks(
        tmp_path / "docs" / "results.md", tmp_path / "docs/data/results.json"
    )
    assert (tmp_path / "docs" / "results.md").read_text() == text
    setup = pages.block(text, "SETUP")  # the seeds and the interval's words follow table1
    n = len(data["table1"]["seeds"])
    assert f"| training seeds | {', '.join(str(k) for k in data['table1']['seeds'])} |" in setup
    assert f"the mean over the {n} seeds" in setup and f"{n} × {n} pairs" in setup
    beyond = pages.block(text, "BEYOND")
    assert "| **+34.9 [+32.6, +37.4]** |" in beyond  # rule 16 on lqr-experts@0.6
    assert pages.block(text.replace("+34.9 [", "+34.8 [", 1), "BEYOND") != pages.results_settings(
        data
    )


def test_settings_beyond_the_paper_are_rebuilt_from_the_committed_study_files(tmp_path):
    """scripts/record_settings.py rebuilds the results page's settings rows from the study
    files in docs/data alone (the run directories it checks the commands against are not in
    the repository): the data file's entry is what it makes, but for that check's flag."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "record_settings", ROOT / "scripts" / "record_settings.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rebuilt, problems = mod.entry(ROOT / "docs" / "data", tmp_path / "no-runs")
    assert problems == []
    stored = json.loads((ROOT / "docs" / "data" / "results.json").read_text())
    stored = stored["settings_beyond_paper"]
    for row in (*rebuilt["rows"], *stored["rows"]):
        row.pop("commands_checked")
    assert rebuilt == stored
    # each command parses at today's preset
    from darl.runfmt.config import load_config

    for row in mod.ROWS:
        load_config("quick", row["with"]), load_config("quick", row["without"])


def _data_numbers() -> set[float]:
    """Every number in the committed data files of docs/data (values and the numbers inside
    their strings), rounded to 0.1, without sign."""
    found: set[float] = set()

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(k)
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, bool):
            return
        elif isinstance(x, int | float):
            found.add(round(abs(float(x)), 1))
        elif isinstance(x, str):
            found.update(round(float(m), 1) for m in re.findall(r"\d+(?:\.\d+)?", x))

    for path in sorted((ROOT / "docs" / "data").glob("*.json")):
        walk(json.loads(path.read_text(encoding="utf-8")))
    return found


DECIMAL = re.compile(r"(?<![\w.§:])\d+\.\d+(?![\w.]*\])")


def _prose_decimals(text: str) -> list[str]:
    """The decimal numbers of a page's prose: outside the generated blocks, code, link
    targets and section numbers."""
    text = re.sub(r"<!-- (\w+) -->.*?<!-- /\1 -->", "", text, flags=re.DOTALL)
    text = FENCE.sub("", text)
    text = INLINE_CODE.sub("", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    return DECIMAL.findall(text)


@pytest.mark.parametrize("page", ["README.md", "docs/results.md"], ids=lambda p: p)
def test_the_reader_pages_hand_written_numbers_are_in_the_data_files(page):
    """A result typed into the README or the results page by hand (outside the generated
    blocks) must be a number of docs/data: every decimal of their prose is found there, so a
    number edited on a page alone, or left behind when its data changed, fails."""
    numbers = _data_numbers()
    missing = [
        m
        for m in _prose_decimals((ROOT / page).read_text(encoding="utf-8"))
        if round(float(m), 1) not in numbers
    ]
    assert not missing, f"{page}: {missing} are in no docs/data file"
    # the check is live: a number typed into the prose that no data file holds is caught
    fake = next(f"{v / 10:.1f}" for v in range(101, 10_000) if round(v / 10, 1) not in numbers)
    assert _prose_decimals(f"DARL got {fake}% [see](x.md#a-1.5), §11.1") == [fake]
