"""The outcome vocabulary of the package: one enum per kind of verdict, in one place.

Modelled on nav2_simple_commander's ``TaskResult``: a small closed set of values that the
cell, the feasibility checks, the loop, the records and the reports pass along as fields,
so that no consumer reads the wording of a message to learn what happened. Every enum is a
``StrEnum``: its members compare equal to, and format and serialise (JSON, ROS strings)
as, their values, which are the strings of the records and of the interfaces.

- :class:`GraspOutcome`: the verdict of one grasp execution (the ``OUTCOME_*`` constants of
  ``bin_picking_interfaces/srv/ExecuteGrasp.srv``; a test checks that they match).
- :class:`GraspPhase`: where in the execution an attempt ended (pre-grasp, approach, ...).
- :class:`FailureClass`: Table IV of the HAF paper (plus collisions) for a failed grasp.
- :class:`StopReason`: why a run of the empty-the-basket loop ended (the EmptyBasket
  action's ``stop_reason``).
- :class:`FeasibilityRejection`: why the executive's checks refused a grasp hypothesis.
- :class:`NoGraspCause`: why a run that stopped with ``no_grasps`` had nothing to execute.
"""
from __future__ import annotations

from enum import StrEnum
from typing import Iterable, Optional


class GraspOutcome(StrEnum):
    """Verdict of one grasp execution by the robot driver (ExecuteGrasp ``outcome``)."""

    SUCCESS = 'success'                              # one object held after lift and hold
    UNREACHABLE = 'unreachable'                      # no arm motion reaches the grasp
    COLLISION_ON_APPROACH = 'collision_on_approach'  # the hand/arm hit something first
    COLLISION_IN_TRANSIT = 'collision_in_transit'    # ... on a planned joint-space path
    EMPTY_GRASP = 'empty_grasp'                      # the fingers closed on nothing
    SLIPPED = 'slipped'                              # between the fingers, lost in the lift
    MULTIPLE_OBJECTS = 'multiple_objects'            # more than one object lifted
    INVALID_REQUEST = 'invalid_request'              # the request was refused as malformed
    PUSHED = 'pushed'                                # a recovery push was carried out (no
    #                                                  object removed; issue 14 item 4)

    @property
    def removes_objects(self) -> bool:
        """True when the attempt took object(s) out of the basket (success or several)."""
        return self in REMOVAL_OUTCOMES

    @property
    def failure_class(self) -> Optional['FailureClass']:
        """Table IV class of a failed attempt; None for a removal."""
        return _FAILURE_CLASS_OF.get(self)


REMOVAL_OUTCOMES = frozenset({GraspOutcome.SUCCESS, GraspOutcome.MULTIPLE_OBJECTS})


class GraspPhase(StrEnum):
    """The stage of a grasp execution at which its verdict was reached."""

    REACHABILITY = 'reachability'    # arm IK / motion planning of the whole pick
    TRANSIT = 'transit'              # planned joint-space motion to the pre-grasp pose
    PRE_GRASP = 'pre_grasp'          # the robot placed at the pre-grasp pose
    APPROACH = 'approach'            # straight approach to the grasp pose
    CLOSE = 'close'                  # force-limited closing
    LIFT = 'lift'                    # lift, hold and verdict
    TRANSFER = 'transfer'            # carrying the held object to the drop-off, release
    VALIDATION = 'validation'        # the request was checked (and refused)
    PUSH = 'push'                    # the straight horizontal push of a recovery motion


class FailureClass(StrEnum):
    """Table IV of the HAF paper (data, path planning, unstable grasp) plus collisions and
    the recovery pushes (attempts that remove nothing by design)."""

    BAD_DATA = 'bad or missing data'
    PATH_PLANNING = 'path planning / reachability'
    UNSTABLE_GRASP = 'unstable grasp'
    COLLISION = 'collision'
    RECOVERY = 'recovery push (no feasible grasp)'   # not a grasp: counted as an attempt


_FAILURE_CLASS_OF = {
    GraspOutcome.EMPTY_GRASP: FailureClass.BAD_DATA,
    GraspOutcome.INVALID_REQUEST: FailureClass.BAD_DATA,
    GraspOutcome.UNREACHABLE: FailureClass.PATH_PLANNING,
    GraspOutcome.SLIPPED: FailureClass.UNSTABLE_GRASP,
    GraspOutcome.COLLISION_ON_APPROACH: FailureClass.COLLISION,
    GraspOutcome.COLLISION_IN_TRANSIT: FailureClass.COLLISION,
    GraspOutcome.PUSHED: FailureClass.RECOVERY,
}


class StopReason(StrEnum):
    """Why a run of the empty-the-basket loop ended (EmptyBasket ``stop_reason``)."""

    EMPTIED = 'emptied'
    NO_GRASPS = 'no_grasps'
    MAX_ATTEMPTS = 'max_attempts'
    MAX_CONSECUTIVE_FAILURES = 'max_consecutive_failures'
    TIME_LIMIT = 'time_limit'
    CANCELED = 'canceled'
    ERROR = 'error'
    RECOVERIES_EXHAUSTED = 'recoveries_exhausted'   # no feasible grasp after the last
    #                                                 recovery push allowed per run


class FeasibilityRejection(StrEnum):
    """Why the executive's checks refused a grasp hypothesis (after its variations)."""

    COLLISION_BASKET = 'collision_basket'    # a hand box hits the basket's floor or walls
    COLLISION_TABLE = 'collision_table'      # ... the table top (table-top scenes)
    COLLISION_CLOUD = 'collision_cloud'      # ... the observed object cloud
    CLOSES_ON_BASKET = 'closes_on_basket'    # a basket (table) box lies between the pads
    UNREACHABLE = 'unreachable'              # the driver's reachability check said no
    NO_IK = 'no_ik'                          # motion plan: no arm configuration at the grasp
    COLLISION_AT_GRASP = 'collision_at_grasp'  # ... every one at the grasp collides
    NO_PATH = 'no_path'                      # ... no path (transit, approach, lift, transfer)
    INVALID_HYPOTHESIS = 'invalid_hypothesis'  # malformed pose or opening beyond the stroke
    REPEATS_FAILURE = 'repeats_failure'      # the same grasp already failed too often
    CLOSES_ON_NOTHING = 'closes_on_nothing'  # no object point between the fingers

    @property
    def is_unreachable(self) -> bool:
        """True for the rejections of the reachability / motion-planning check."""
        return self in (FeasibilityRejection.UNREACHABLE, FeasibilityRejection.NO_IK,
                        FeasibilityRejection.COLLISION_AT_GRASP, FeasibilityRejection.NO_PATH)

    @property
    def is_collision(self) -> bool:
        """True for the rejections of the collision check."""
        return self in (FeasibilityRejection.COLLISION_BASKET,
                        FeasibilityRejection.COLLISION_TABLE,
                        FeasibilityRejection.COLLISION_CLOUD,
                        FeasibilityRejection.CLOSES_ON_BASKET)


class NoGraspCause(StrEnum):
    """Why the loop had no grasp to execute (a ``no_grasps`` stop or event)."""

    PLANNER_FOUND_NONE = 'planner_found_none'      # the planner(s) returned no hypothesis
    ONLY_REPEATS = 'only_repeats'                  # every hypothesis repeats a failed grasp
    UNREACHABLE = 'unreachable'                    # the first rejection was unreachable
    COLLISION = 'collision'                        # the first rejection was a collision
    INFEASIBLE = 'infeasible'                      # refused for another reason


def no_grasp_cause(rejections: Iterable[Iterable[FeasibilityRejection]],
                   blocked: int) -> NoGraspCause:
    """The cause of a plan with hypotheses but none feasible.

    ``rejections``: per checked hypothesis, the rejection kinds of its variations (in the
    order checked); ``blocked``: hypotheses skipped as repeats of failures. The first
    checked hypothesis decides: unreachable if any of its variations was unreachable, else
    collision if any collided; nothing checked but some blocked: only repeats.
    """
    kinds = [set(kinds) for kinds in rejections]
    if not kinds:
        return NoGraspCause.ONLY_REPEATS if blocked else NoGraspCause.INFEASIBLE
    first = kinds[0]
    if any(kind.is_unreachable for kind in first):
        return NoGraspCause.UNREACHABLE
    if any(kind.is_collision for kind in first):
        return NoGraspCause.COLLISION
    return NoGraspCause.INFEASIBLE
