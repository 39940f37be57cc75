"""The documentation cannot drift: docs/leaves.md is what the code generates, every link
in README.md and docs/ points at a file (and heading) of the repository, and
``bt-search leaves TREE`` lists the leaves that the tree's ``imports:`` bring in."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bt_search.cli import main
from bt_search.language.reference import leaves_markdown

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
DOC_FILES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]

# [text](target) outside code; the target has no spaces (titles are not used here)
_LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")


def _prose(path: Path) -> str:
    """The file's text without fenced code blocks and inline code (links there are text)."""
    return _CODE.sub("", _FENCE.sub("", path.read_text()))


def _slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces -> '-'."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = _FENCE.sub("", path.read_text())
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} +(.+?) *#*$", text, re.M)}


def test_leaves_md_is_what_the_generator_makes():
    made = leaves_markdown()
    assert (DOCS / "leaves.md").read_text() == made, (
        "docs/leaves.md is out of date: run `make docs` (bt-search leaves --markdown)"
    )


def test_leaves_md_covers_every_node_type_and_standard_leaf():
    from bt_search.language.nodes import NODE_TYPES
    from bt_search.language.registry import registry

    text = (DOCS / "leaves.md").read_text()
    standard = [n for n, c in registry().items() if c.__module__.startswith("bt_search.leaves")]
    assert len(standard) >= 10
    for name in [*NODE_TYPES, *standard]:
        assert f"### `{name}`" in text, name


def test_cli_markdown_is_the_generated_doc(capsys):
    assert main(["leaves", "--markdown"]) == 0
    assert capsys.readouterr().out == leaves_markdown()


@pytest.mark.parametrize("doc", DOC_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files_of_the_repository(doc):
    links = _LINK.findall(_prose(doc))
    if doc.name != "leaves.md":
        assert links, f"{doc} has no links at all: is the link pattern broken?"
    for target in links:
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        dest = (doc.parent / path_part).resolve() if path_part else doc
        assert dest.is_relative_to(ROOT), f"{doc.name}: {target} points outside the repository"
        assert dest.exists(), f"{doc.name}: {target} points at a missing file"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{doc.name}: {target}: no such heading"


def test_readme_does_not_send_users_outside_the_repository():
    for doc in DOC_FILES:
        text = doc.read_text()
        assert "../shared" not in text, doc
        assert "DESIGN.md" not in text, doc


def test_leaves_with_a_tree_lists_the_leaves_of_its_imports(tmp_path, capsys):
    tree = tmp_path / "uses_dummies.yaml"
    tree.write_text(
        "name: uses_dummies\n"
        "imports: [leaves_for_tests]\n"  # tests/ is on sys.path under pytest
        "root:\n"
        "  sequence: [dummy_config: {count: 2}, dummy_status]\n"
    )
    assert main(["leaves", str(tree)]) == 0
    out = capsys.readouterr().out
    head, sep, imported = out.partition("LEAVES FROM THE TREE'S IMPORTS")
    assert sep, out[-400:]
    assert "leaves_for_tests" in imported.splitlines()[0]
    for name in ("dummy_config", "dummy_status", "dummy_writer"):
        assert f"\n  {name}\n" in imported
    assert "count: int (required)" in imported
    assert "\n  observe\n" in head  # the standard leaves are still listed, before them

    assert main(["leaves", "--markdown", str(tree)]) == 0
    md = capsys.readouterr().out
    assert md.startswith(leaves_markdown().rstrip("\n"))
    assert "### `dummy_config`" in md.split("leaves_for_tests", 1)[1]


def test_leaves_with_a_broken_tree_is_a_one_line_error(tmp_path, capsys):
    tree = tmp_path / "broken.yaml"
    tree.write_text("name: broken\nimports: [no_such_leaf_module]\nroot: observe\n")
    assert main(["leaves", str(tree)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{tree}:2:11: error: cannot import leaf module 'no_such_leaf_module'")
    assert "\n" not in err
