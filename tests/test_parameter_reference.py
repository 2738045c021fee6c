"""docs/parameters.md matches what the nodes declare (regenerate with the tool if not)."""
import importlib.util
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parent.parent / 'tools' / 'parameter_reference.py'


def _tool():
    spec = importlib.util.spec_from_file_location('parameter_reference', TOOL)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


def test_parameter_reference_is_up_to_date():
    tool = _tool()
    assert tool.OUTPUT.read_text() == tool.render(), \
        'docs/parameters.md is stale: run python tools/parameter_reference.py'


def test_check_and_help_write_nothing(tmp_path, capsys):
    """--check and --help never write the file; --check exits 1 on a stale one."""
    tool = _tool()
    tool.OUTPUT = tmp_path / 'parameters.md'
    tool.OUTPUT.write_text('stale')
    assert tool.main(['--check']) == 1
    with pytest.raises(SystemExit):
        tool.main(['--help'])
    assert tool.OUTPUT.read_text() == 'stale'
    tool.OUTPUT.write_text(tool.render())
    assert tool.main(['--check']) == 0
