"""The README's parameter reference is the schema's own table (no drift), once."""
from pathlib import Path

import pytest

from aan_core import params

pytestmark = pytest.mark.unit


def test_readme_parameter_table_matches_the_schema():
    readme = (Path(__file__).resolve().parents[3] / "README.md").read_text()
    section = readme[readme.index("## Parameters\n"):]
    tables = section[section.index("| parameter |"):]
    assert tables.strip() == params.markdown_table().strip(), "regenerate with: python -m aan_core.params"
