"""ROS 2 node ``haf_grasp_planner``: serves ``~/plan_grasps`` (PlanGrasps) with the HAF core
and publishes ``~/markers`` (MarkerArray) for RViz.

Thin by design (see VGN's vgn_server.py): parameters come from config/haf_grasp_planner.yaml
through ``declare_settings``; the request conversion, the reply and the markers are the
shared :class:`bin_picking.planner_node.GraspPlannerNode`; the planning is
``HafPlanner.plan``. Markers (in the cloud's frame, see ``bin_picking.grasp_markers``): the
grasp classification grid of the best grasp's roll/tilt as bars (Fig. 7, ``haf_gcg``), the
negative vertices (``haf_gcg_negative``) and the top grasps (``haf_grasps``,
``haf_fingers``, ``haf_contacts``).
"""
from __future__ import annotations

from bin_picking.haf_grasping.planner import HafPlanner, NEIGHBOUR_WEIGHT_SUM
from bin_picking.haf_grasping.settings import HafSettings, NODE_NAME
from bin_picking.node_support import spin_node
from bin_picking.planner_node import GraspPlannerNode


class HafGraspPlannerNode(GraspPlannerNode):
    """The HAF planner as a service (see the module docstring and GraspPlannerNode)."""

    haf_weight_sum = NEIGHBOUR_WEIGHT_SUM

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, HafSettings, **node_options)
        self.get_logger().info(
            f'HAF planner ready: hand {self.planner.hand.name}, model with '
            f'{len(self.planner.model.support_vectors)} support vectors, '
            f'{self.settings.roll_count} rolls x tilts {list(self.settings.tilts_deg)} deg')

    def make_core(self, settings: HafSettings, previous) -> HafPlanner:
        """A HAF core; on a parameter change the trained model and hand are kept."""
        if previous is None:
            return HafPlanner(settings)
        return HafPlanner(settings, model=previous.model, hand=previous.hand)

    def marker_grasps(self) -> int:
        """The ``marker_grasps`` parameter."""
        return self.settings.marker_grasps


def main(args=None) -> int:
    """Entry point of ``ros2 run bin_picking haf_grasp_planner``."""
    return spin_node(HafGraspPlannerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
