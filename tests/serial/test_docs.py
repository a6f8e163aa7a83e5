"""The documentation stays true: docs/scenes.md holds exactly the schema's
key table, the README stays short and names both commands, its scene
example is a valid scene, and every relative link in README.md and docs/
points at a file (and heading) that exists."""
import re
from pathlib import Path

from hgd_mpi import load_scene
from hgd_mpi.docs import SCENES_DOC, keys_markdown, table_in

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
DOCS = REPO / "docs"
README_LIMIT = 10 * 1024       # bytes: the README is an entry point; topics live in docs/


def test_scenes_doc_key_table_is_the_schema():
    assert SCENES_DOC == DOCS / "scenes.md"
    table = table_in(SCENES_DOC.read_text())
    assert table == keys_markdown(), "regenerate it: python -m hgd_mpi.docs"


def test_key_table_prints_a_run_of_list_lengths_as_a_range():
    table = keys_markdown()
    assert "2–1024 numbers" in table
    assert " or 3 or " not in table
    assert "| 1–3 numbers, each in [1, 2147483647] |" in table          # shape and grid: 1-D to 3-D
    from hgd_mpi.schema import Key
    two = Key("list", None, "cells", "", lo=1, hi=2**31 - 1, length=(1, 2))
    assert two.range_text() == "1 or 2 numbers, each in [1, 2147483647]"   # two lengths stay a choice


def test_readme_is_at_most_10_kib():
    size = len(README.read_bytes())
    assert size <= README_LIMIT, f"README.md is {size} bytes; move detail into docs/"


def test_readme_names_both_commands():
    text = README.read_text()
    assert "./dev.sh run" in text and "./dev.sh test" in text
    ci = (REPO / ".ci" / "run").read_text()
    assert re.search(r"^\./dev\.sh test$", ci, re.M)


def test_readme_scene_example_is_a_valid_scene():
    blocks = re.findall(r"```toml\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README.md has no scene example"
    for block in blocks:
        scene = load_scene(block)
        assert scene.dt > 0


def anchors(markdown):
    """The heading anchors a markdown renderer makes (GitHub's rule: lower
    case, punctuation dropped, spaces to hyphens)."""
    heads = re.findall(r"^#+ (.+)$", markdown, re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_relative_links_and_anchors_resolve():
    missing = []
    for page in [README, *sorted(DOCS.glob("*.md"))]:
        for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)]*))?\)", page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue                                  # http:, https:, mailto:
            path = (page.parent / target).resolve() if target else page
            if not path.exists():
                missing.append(f"{page.relative_to(REPO)} -> {target}")
            elif anchor and path.suffix == ".md" and anchor not in anchors(path.read_text()):
                missing.append(f"{page.relative_to(REPO)} -> {target}#{anchor}")
    assert not missing, missing
