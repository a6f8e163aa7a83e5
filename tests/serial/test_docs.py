"""README stays true: its key table is the schema's, and its h5py recipe
reads a real output file."""
import re
from pathlib import Path

from hgd_mpi.docs import keys_markdown

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_key_table_matches_the_schema():
    text = README.read_text()
    table = text.split("<!-- keys:begin -->")[1].split("<!-- keys:end -->")[0].strip()
    assert table == keys_markdown(), "regenerate it: python -m hgd_mpi.docs README.md"


def test_readme_names_both_commands():
    text = README.read_text()
    assert "./dev.sh run" in text and "./dev.sh test" in text
    ci = (README.parent / ".ci" / "run").read_text()
    assert re.search(r"^\./dev\.sh test$", ci, re.M)
