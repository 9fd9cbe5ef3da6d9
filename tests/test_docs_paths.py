"""The docs are reference: every repository path they name exists, and neither they, the
Makefile nor the manifests' comments pin a commit or cite an issue number (name the
feature instead: git keeps the history)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "datafactory"
DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md", ROOT / "BENCHMARKS.md"]

TOP_DIRS = ("datafactory", "docs", "examples", "manifests", "recipes", "scenes", "tests", "tools")
TOP_FILES = ("README.md", "BENCHMARKS.md", "Makefile", "pyproject.toml", "mkdocs.yml")
PACKAGES = tuple(sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").is_file()))

CODE = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")
ISSUE = re.compile(r"\bissues?\s+#?\d+", re.IGNORECASE)
# 7-40 hex digits with at least one letter and one digit (a commit, not a number or a
# word), standing alone (not inside a file name such as densenet161-8d451a50.pth)
COMMIT = re.compile(r"(?<![\w./-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![\w-]|\.\w)")
GENERATED_RESULTS = re.compile(r"recipes/[a-z0-9-]+/results\.json$")
PLACEHOLDER = re.compile(r"[A-Z][A-Z_]+(\.\w+)?")  # recipes/NAME/, OUT/flights.json
ENV_ID = re.compile(r"datafactory/[A-Z]\w*-v\d+")  # a Gymnasium id, not a path


def repo_path(token: str) -> str | None:
    """``token`` as a path of this repository, or None when it names none (an output
    folder, a URL, a placeholder, a module path written with dots)."""
    t = token.strip().rstrip(".,:;)").split("::")[0]
    if not t or any(c in t for c in " {}<>*$?|=\"'") or t.startswith(("/", "~", "http")):
        return None
    first = t.split("/")[0]
    if ENV_ID.fullmatch(t) or any(PLACEHOLDER.fullmatch(seg) for seg in t.split("/")):
        return None
    if "/" not in t:
        return t if t in TOP_FILES else None
    if first in TOP_DIRS:
        return t
    if first in PACKAGES or (first.endswith(".py") and (PKG / first).is_file()):
        return f"datafactory/{t}"  # the docs name package modules from the package root
    return None


def _named_paths(path: Path) -> set[str]:
    text = path.read_text(encoding="utf-8")
    tokens = CODE.findall(text)
    found = {p for t in tokens for part in t.split() for p in [repo_path(part)] if p}
    for link in LINK.findall(text):
        if link.startswith(("http:", "https:", "mailto:")):
            continue
        # beside the page, or (docs/hooks.py serves them) from the repository root
        target = (path.parent / link).resolve()
        if not target.exists() and (ROOT / link).exists():
            target = (ROOT / link).resolve()
        if ROOT in target.parents or target == ROOT:
            found.add(str(target.relative_to(ROOT)))
    return found


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_a_doc_names_exists(doc):
    missing = sorted(
        p for p in _named_paths(doc) if not (ROOT / p).exists() and not GENERATED_RESULTS.search(p)
    )
    assert not missing, f"{doc.relative_to(ROOT)} names paths that do not exist: {missing}"


def test_the_path_finder_sees_what_the_docs_name():
    assert repo_path("io/run.py") == "datafactory/io/run.py"  # the kind of slip it catches
    assert repo_path("manifests/smoke.toml") == "manifests/smoke.toml"
    assert repo_path("out/smoke/index.json") is None  # an output, made by a command
    assert repo_path("datafactory fly") is None
    assert repo_path("recipes/NAME/recipe.toml") is None  # a placeholder
    layout = _named_paths(ROOT / "docs" / "layout.md")
    assert "datafactory/train" in {p.rstrip("/") for p in layout}


def _comment_lines(path: Path) -> list[str]:
    """The comments of a Makefile or TOML file (a ``#`` outside a string; good enough for
    these files, whose values hold no ``#``)."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if "#" in line:
            out.append(line[line.index("#") :])
    return out


def _pinned_texts() -> list[tuple[str, str]]:
    texts = [(str(p.relative_to(ROOT)), p.read_text(encoding="utf-8")) for p in DOCS]
    for p in [ROOT / "Makefile", *sorted((ROOT / "manifests").glob("*.toml"))]:
        texts.append((str(p.relative_to(ROOT)), "\n".join(_comment_lines(p))))
    return texts


@pytest.mark.parametrize("name,text", _pinned_texts(), ids=[n for n, _ in _pinned_texts()])
def test_no_commit_pins_or_issue_numbers(name, text):
    issues = sorted({m.group(0) for m in ISSUE.finditer(text)})
    commits = sorted({m.group(0) for m in COMMIT.finditer(text)})
    assert not issues, f"{name} cites issue numbers (name the feature instead): {issues}"
    assert not commits, f"{name} pins commits (git keeps the history): {commits}"


def test_the_pin_patterns_catch_pins_and_spare_numbers():
    assert ISSUE.search("the blocked case (issue 19)") and ISSUE.search("issues 19 and 20")
    assert COMMIT.search("code at commit a216f70") and COMMIT.search("at bfe3fa8;")
    assert not COMMIT.search("20,000 samples at 2026122 and 1234567")  # digits only
    assert not COMMIT.search("a defaced facade")  # letters only
    assert not COMMIT.search("torchvision's densenet161-8d451a50.pth")  # a file name


SECTION_REF = re.compile(r'(BENCHMARKS\.md|changelog)(?:\.md)?\)?,? \(?"([^"]+)"')


def _headings(path: Path) -> list[str]:
    """A page's section titles, a changelog entry's without its date."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            out.append(re.sub(r"^[\d-]+( to [\d-]+)?: ", "", line[3:]).strip().lower())
    return out


def test_every_section_the_docs_cite_exists():
    """``BENCHMARKS.md "Title"`` and ``changelog, "title"`` name a section there (the start
    of its title is enough)."""
    pages = {
        "BENCHMARKS.md": _headings(ROOT / "BENCHMARKS.md"),
        "changelog": _headings(ROOT / "docs" / "changelog.md"),
    }
    texts = [p for p in DOCS if p.name != "BENCHMARKS.md"]
    texts += [ROOT / "Makefile", *sorted((ROOT / "manifests").glob("*.toml"))]
    bad = []
    for p in texts:
        text = p.read_text(encoding="utf-8").replace("\n# ", "\n")
        for page, title in SECTION_REF.findall(text):
            want = " ".join(title.split()).lower()
            if not any(h.startswith(want) for h in pages[page]):
                bad.append(f"{p.relative_to(ROOT)}: {page} {title!r}")
    assert not bad, bad
