"""The documentation holds together: the README stays a front door, every
relative link and image in README.md and docs/ resolves (anchors included, as
GitHub slugs headings), docs/benchmarks.md lists every benchmark, the docs
carry no dated runs or to-dos, every benchmark file names a commit that
exists, and the README's Python example runs as it stands."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import unicodedata
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_MAX_LINES = 220
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
# [text](target) and ![alt](target), with an optional "title"; the text may hold one level of brackets.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"(`+).*?\1")
COMMIT = re.compile(r"\bcommit\s+`?([0-9a-f]{7,40})\b")
RAN_ON = re.compile(r"(?:\bran on|\bat|\bcommitted in) commit\s+`?([0-9a-f]{7,40})\b", re.I)


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_lines(text: str) -> Iterator[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup dropped, lower case, punctuation
    other than '-' and '_' removed, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text stays
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").lower()
    kept = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LNM")
    return kept.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor on a page; repeated headings get -1, -2, … as on GitHub."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(path: Path) -> Iterator[tuple[int, str]]:
    """(line number, target) of every link and image outside code."""
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        for m in LINK.finditer(INLINE_CODE.sub("", line)):
            yield number, m.group(1)


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    """What does not resolve on one page of the tree at root, as 'file:line: target (why)'."""
    problems = []
    for number, target in links(path):
        where = f"{path.relative_to(root)}:{number}: {target}"
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # https:, mailto:, …: not ours to check
            continue
        if not target:
            problems.append(f"{where} (empty link)")
            continue
        file_part, _, anchor = target.partition("#")
        goal = (path.parent / file_part).resolve() if file_part else path
        if not goal.is_relative_to(root):
            problems.append(f"{where} (outside the repository)")
        elif not goal.exists():
            problems.append(f"{where} (no such file)")
        elif anchor:
            if goal.suffix != ".md" or goal.is_dir():
                problems.append(f"{where} (an anchor into a file that is not a Markdown page)")
            elif anchor not in anchors(goal):
                problems.append(f"{where} (no heading with the anchor #{anchor})")
    return problems


def test_the_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines, at most {README_MAX_LINES}"


def test_the_readme_links_every_docs_page():
    linked = {(ROOT / t.partition("#")[0]).resolve() for _, t in links(ROOT / "README.md")}
    missing = [p.name for p in sorted((ROOT / "docs").glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"README.md links no docs page {missing}"


def test_the_benchmarks_page_indexes_every_benchmark():
    index = ROOT / "docs" / "benchmarks.md"
    linked = {(index.parent / t.partition("#")[0]).resolve() for _, t in links(index)}
    missing = [p.name for p in sorted((ROOT / "benchmarks").glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"docs/benchmarks.md does not list {missing}"


def test_every_link_and_image_resolves():
    checked = [p for p in pages() if any(True for _ in links(p))]
    assert ROOT / "README.md" in checked and len(checked) > 1
    problems = [problem for page in pages() for problem in broken_links(page)]
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_a_broken_link_or_anchor_is_found(tmp_path):
    # The check above can fail: a copy of the pages with one break of each kind.
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / "docs", copy / "docs")
    (copy / "README.md").write_text("# T\n\n## A heading\n\n[ok](#a-heading) [ok](docs/)\n", encoding="utf-8")
    readme = copy / "README.md"
    assert broken_links(readme, copy) == []
    readme.write_text(
        readme.read_text(encoding="utf-8")
        + "[gone](docs/no_such_page.md) ![gone](docs/no_such.png) [bad](#no-heading) [bad](docs/cli.md#nowhere)\n"
        + "`[code](is/not/a/link.md)` [out](../../outside.md)\n\n```\n[fenced](is/not/a/link.md)\n```\n",
        encoding="utf-8",
    )
    (tmp_path / "outside.md").write_text("# Outside\n", encoding="utf-8")
    found = broken_links(readme, copy)
    assert [f.split(" (")[1] for f in found] == [
        "no such file)",
        "no such file)",
        "no heading with the anchor #no-heading)",
        "no heading with the anchor #nowhere)",
        "outside the repository)",
    ], found


def test_headings_slug_as_on_github():
    assert slug("On a GPU: `scripts/device_check.sh`") == "on-a-gpu-scriptsdevice_checksh"
    assert slug("Physics and numerics") == "physics-and-numerics"
    assert slug("Output: Lensed Scene") == "output-lensed-scene"
    assert slug("Camera, sky & compositing") == "camera-sky--compositing"
    assert slug("Über 4.2 LTS") == "über-42-lts"


def test_the_docs_carry_no_dated_runs_or_todos():
    stale = re.compile(r"\b20\d\d-\d\d-\d\d\b|\bTODO\b|\bFIXME\b|\bXXX\b|await(?:s|ing)? a rerun", re.I)
    found = [
        f"{page.relative_to(ROOT)}:{number}: {line.strip()}"
        for page in pages()
        for number, line in prose_lines(page.read_text(encoding="utf-8"))
        if stale.search(line)
    ]
    assert not found, "dated runs or to-dos (they belong in benchmarks/ or an issue):\n" + "\n".join(found)


def git(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)


def test_every_benchmark_names_a_commit_that_exists():
    files = sorted((ROOT / "benchmarks").glob("*.md"))
    assert files
    unstated = [f.name for f in files if not RAN_ON.search(f.read_text(encoding="utf-8"))]
    assert not unstated, f"benchmark files that state no commit they ran on ('Ran on commit <hash>'): {unstated}"
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    try:
        inside = git("rev-parse", "--is-inside-work-tree").stdout.strip() == "true"
    except (OSError, subprocess.SubprocessError):
        inside = False
    if not inside:
        pytest.skip("not a git checkout")
    if git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        pytest.skip("a shallow clone lacks the history the benchmarks name")
    missing = [
        f"{f.name}: {h}"
        for f in files
        for h in sorted(set(COMMIT.findall(f.read_text(encoding="utf-8"))))
        if git("cat-file", "-e", f"{h}^{{commit}}").returncode != 0
    ]
    assert not missing, f"benchmark files name commits that are not in the repository: {missing}"


def readme_python_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("\n## Python\n") :]
    section = section[: section.index("\n## ", 1)]
    (script,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return script


def test_the_readmes_python_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("gravlensx")
    script = readme_python_example()
    assert len(script.splitlines()) <= 15
    os.symlink(ROOT / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    exec(compile(script, "README.md (Python)", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out.splitlines()
    traced, _, rays = printed[0].partition(" of ")
    assert 0 < int(traced) < int(rays.split()[0])
    assert printed[1] == "[1]"
    assert (tmp_path / "two_black_holes.png").stat().st_size > 0
