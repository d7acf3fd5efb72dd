"""The README's parameter reference is the schema's own table (no drift)."""
from pathlib import Path

from aan_core import params


def test_readme_parameter_table_matches_the_schema():
    readme = Path(__file__).resolve().parents[3] / "README.md"
    assert params.markdown_table() in readme.read_text(), "regenerate with: python -m aan_core.params"
