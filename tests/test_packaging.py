"""The package layout that ``colcon build --symlink-install`` needs (issue 15 item 3).

colcon's symlink install links ``setup.py``, ``setup.cfg`` and the top-level package folder
``bin_picking/`` into its build folder, runs ``setup.py develop`` there and puts that folder
on PYTHONPATH. It refuses a ``package_dir`` that maps ``bin_picking`` to itself, and it does
not link remapped folders. So: no ``package_dir``, and every root sub-package folder is
reached through a relative link ``bin_picking/<sub> -> ../<sub>``. The last test rebuilds
that build folder (one link to ``bin_picking/``) and imports the sub-packages through it, the
way a symlink-installed workspace does: each module resolves to its source file, so an edit
shows without a rebuild.
"""
import ast
import os
import subprocess
import sys

from conftest import REPO


def _setup_call() -> ast.Call:
    tree = ast.parse((REPO / 'setup.py').read_text())
    return next(node for node in ast.walk(tree) if isinstance(node, ast.Call)
                and getattr(node.func, 'id', None) == 'setup')


def _subpackages() -> list:
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'SUBPACKAGES':
            return [element.value for element in node.value.elts]
    raise AssertionError('setup.py has no SUBPACKAGES list')


def test_setup_has_no_package_dir_and_the_subpackages_are_relative_links():
    keywords = {keyword.arg for keyword in _setup_call().keywords}
    assert 'package_dir' not in keywords
    subpackages = _subpackages()
    assert len(subpackages) >= 5
    for sub in subpackages:
        link = REPO / 'bin_picking' / sub
        assert link.is_symlink(), f'{link} is not a symbolic link'
        assert os.readlink(link) == f'../{sub}'
        assert (link / '__init__.py').is_file()


def test_sub_packages_import_from_the_source_through_a_colcon_style_build_folder(tmp_path):
    build = tmp_path / 'build' / 'bin_picking'
    build.mkdir(parents=True)
    (build / 'bin_picking').symlink_to(REPO / 'bin_picking')
    modules = [f'bin_picking.{sub}' for sub in _subpackages()]
    code = ('import importlib, os, sys\n'
            f'for name in {modules!r}:\n'
            '    module = importlib.import_module(name)\n'
            '    print(name, os.path.realpath(module.__file__))\n')
    env = dict(os.environ, PYTHONPATH=str(build), PYTHONSAFEPATH='1')
    output = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120, check=True).stdout
    resolved = dict(line.split(' ', 1) for line in output.splitlines())
    for name in modules:
        sub = name.split('.', 1)[1]
        assert resolved[name] == str((REPO / sub / '__init__.py').resolve()), resolved
