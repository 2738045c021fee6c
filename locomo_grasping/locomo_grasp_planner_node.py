"""ROS 2 node ``locomo_grasp_planner``: serves ``~/plan_grasps`` (PlanGrasps) with the LoCoMo
core and publishes ``~/markers`` (MarkerArray) for RViz.

Thin by design (see VGN's vgn_server.py): parameters come from
config/locomo_grasp_planner.yaml through ``declare_settings``; the request conversion, the
reply and the markers are the shared :class:`bin_picking.planner_node.GraspPlannerNode`;
the planning is ``LocomoPlanner.plan``. Markers (in the cloud's frame, see
``bin_picking.grasp_markers``): the down-sampled cloud coloured by the LoCoMo probability
(red low, yellow, green high, as in the paper's Fig. 1, ``locomo_points``) and the top
grasps (``locomo_grasps``, ``locomo_fingers``, ``locomo_contacts``).
"""
from __future__ import annotations

import numpy as np

from bin_picking.locomo_grasping.planner import LocomoPlanner
from bin_picking.locomo_grasping.settings import LocomoSettings, NODE_NAME
from bin_picking.node_support import spin_node
from bin_picking.planner_node import GraspPlannerNode


class LocomoGraspPlannerNode(GraspPlannerNode):
    """The LoCoMo planner as a service (see the module docstring and GraspPlannerNode)."""

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, LocomoSettings, **node_options)
        self.get_logger().info(
            f'LoCoMo planner ready: hand {self.planner.hand.name}, rho '
            f'{self.settings.rho * 1000:.0f} mm, {self.settings.finger_angles} finger poses '
            f'per point, friction angle {np.degrees(self.settings.friction_angle):.0f} deg')

    def make_core(self, settings: LocomoSettings, previous) -> LocomoPlanner:
        """A LoCoMo core; on a parameter change the hand is kept."""
        return LocomoPlanner(settings, hand=None if previous is None else previous.hand)


def main(args=None) -> int:
    """Entry point of ``ros2 run bin_picking locomo_grasp_planner``."""
    return spin_node(LocomoGraspPlannerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
