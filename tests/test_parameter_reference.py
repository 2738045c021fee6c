"""docs/parameters.md matches what the nodes declare (regenerate with the tool if not)."""
import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parent.parent / 'tools' / 'parameter_reference.py'


def test_parameter_reference_is_up_to_date():
    spec = importlib.util.spec_from_file_location('parameter_reference', TOOL)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.OUTPUT.read_text() == tool.render(), \
        'docs/parameters.md is stale: run python tools/parameter_reference.py'
