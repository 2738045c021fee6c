"""ament_python package bin_picking: grasp planners, basket detector, executive, simulated cell.

The folders at the repository root are installed as sub-packages of ``bin_picking``
(``bin_picking.haf_grasping``, ``bin_picking.robot_driver``, ...), so nothing with a generic
name lands at the top of site-packages. They are reached through the relative symbolic links
``bin_picking/<sub> -> ../<sub>``, so the layout is the plain one (no ``package_dir``):
``colcon build --symlink-install`` (``setup.py develop`` in colcon's build folder, which
links ``bin_picking/`` only) then imports every sub-package from the source tree, and
``pip install .`` copies the files behind the links. A ``package_dir`` mapping here made
colcon refuse the symlink install ("package_dir contains a mapping from 'bin_picking' to
'bin_picking' which is also a key"), and colcon does not link remapped folders.
"""
import os
from glob import glob

from setuptools import setup

package_name = 'bin_picking'

# node executable -> module:function
NODES = {
    'robot_driver': 'bin_picking.robot_driver.robot_driver_node:main',
    'basket_detector': 'bin_picking.basket_detector.basket_detector_node:main',
    'haf_grasp_planner': 'bin_picking.haf_grasping.haf_grasp_planner_node:main',
    'locomo_grasp_planner': 'bin_picking.locomo_grasping.locomo_grasp_planner_node:main',
    'executive': 'bin_picking.executive.executive_node:main',
}
# other programs installed beside the nodes (lib/bin_picking), e.g. for the launch file
PROGRAMS = {
    'empty_basket_client': 'bin_picking.executive.send_goal:main',
}
SUBPACKAGES = ['haf_grasping', 'locomo_grasping', 'basket_detector', 'executive',
               'robot_driver']


def _write_launchers() -> list:
    """Write one small launcher per node for lib/bin_picking (used by ``ros2 run``).

    colcon installs console scripts there through setup.cfg; ``pip install`` does not, so
    the same launchers also travel as data files.
    """
    here = os.path.dirname(os.path.abspath(__file__))
    out_dir = os.path.join(here, 'build', 'launchers')
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, target in {**NODES, **PROGRAMS}.items():
        module, function = target.split(':')
        path = os.path.join(out_dir, name)
        with open(path, 'w') as launcher:
            launcher.write(
                '#!/usr/bin/env python3\n'
                f'"""Start the {name} node (installed for ros2 run)."""\n'
                'import sys\n\n'
                'from bin_picking.launcher_support import ensure_own_ros_libraries\n\n'
                'ensure_own_ros_libraries()\n\n'
                f'from {module} import {function}  # noqa: E402\n\n'
                f'sys.exit({function}())\n')
        os.chmod(path, 0o755)
        paths.append(os.path.relpath(path, here))
    return paths


packages = [package_name] + [f'{package_name}.{sub}' for sub in SUBPACKAGES]
# sub-packages that live inside bin_picking/ itself
packages += [f'{package_name}.benchmarks']

setup(
    name=package_name,
    version='0.1.0',
    packages=packages,
    package_data={f'{package_name}.haf_grasping': ['data/*.npz', 'data/*.json'],
                  package_name: ['data/*.srdf']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/scripts', sorted(glob('scripts/*.sh'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
        ('lib/' + package_name, _write_launchers()),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='bin_picking developers',
    maintainer_email='bin-picking@example.org',
    description='Empty a basket of unknown objects from point clouds: HAF and LoCoMo grasp '
                'planners, basket detection, an executive and a pybullet cell.',
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [f'{name} = {target}'
                            for name, target in {**NODES, **PROGRAMS}.items()]
        + ['bin-picking = bin_picking.cli:main'],
    },
)
