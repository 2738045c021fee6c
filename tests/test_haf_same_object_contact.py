"""HAF in clutter (issue 14, session 7): a point contact on a pad lets the object squeeze out
(basket slips: the true contact normals were 35-80 deg off the closing axis), so a grasp
with a short pad contact loses ``same_object_contact_penalty`` x the missing fraction, but
only when the same segmented object has a grasp that touches over ``min_contact_length``:
objects that offer nothing but point contacts (a box wider than the stroke) keep their
order. Seeded synthetic clouds, the shipped model, the PG70. No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.grasp import GraspCandidate
from bin_picking.haf_grasping.planner import _prefer_long_contacts_per_object
from test_haf_centre_of_mass import box_points
from test_haf_contact import model, plan  # noqa: F401  (the model fixture)

ON = dict(short_contact_penalty=0.0, same_object_contact_penalty=0.3,
          min_contact_length=0.006)
OFF = dict(short_contact_penalty=0.0, same_object_contact_penalty=0.0)


def candidate(score: float, contact: float, segment: int, rim: bool = False):
    return GraspCandidate(pose=np.eye(4), opening_width=0.068, score=score, planner='haf',
                          finger_points=np.zeros((2, 3)),
                          details={'contact_length': contact, 'segment': segment,
                                   'rim_grasp': rim})


def test_only_short_contacts_of_objects_with_a_long_contact_grasp_are_lowered():
    grasps = [candidate(1.0, 0.002, 0), candidate(0.9, 0.015, 0),   # object 0: a face grasp
              candidate(0.8, 0.0, 0, rim=True),                      # a rim grasp: exempt
              candidate(0.7, 0.001, 1), candidate(0.6, 0.003, 1),    # object 1: points only
              candidate(0.5, 0.0, -1), candidate(0.4, math.nan, 0)]  # no object / no contact
    _prefer_long_contacts_per_object(grasps, 0.006, 0.3)
    assert [g.score for g in grasps] == pytest.approx(
        [1.0 - 0.3 * (1 - 2 / 6), 0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    assert grasps[0].details['same_object_contact_penalty'] == pytest.approx(0.2)
    assert grasps[3].details['same_object_contact_penalty'] == 0.0


def test_a_corner_pinch_gives_way_to_a_face_grasp_of_the_same_box(model):  # noqa: F811
    """A 60 mm cube turned 0.3 rad (its faces fit the 68 mm stroke): without the rule the
    top five grasps hold a corner pinch (1-2 mm); with it every one of the five touches
    over at least min_contact_length."""
    points = box_points((0.06, 0.06, 0.05), 0.3)
    planner, before = plan(model, points, **OFF)
    _, after = plan(model, points, **ON)

    def contacts(grasps):
        return [planner.contact_length(g.pose, points, g.opening_width) for g in grasps[:5]]
    assert min(contacts(before)) < 0.003
    assert min(contacts(after)) >= 0.006


def test_a_box_with_nothing_but_point_contacts_keeps_its_grasps(model):  # noqa: F811
    """A 90 mm cube turned 45 deg is wider than the stroke across every face: its grasps are
    corner pinches, none touches over min_contact_length, so the rule changes nothing."""
    points = box_points((0.09, 0.09, 0.05), math.pi / 4)
    _, before = plan(model, points, **OFF)
    _, after = plan(model, points, **ON)
    assert [g.score for g in after] == pytest.approx([g.score for g in before])
    assert all(g.details['same_object_contact_penalty'] == 0.0 for g in after)


def test_the_rule_works_with_the_centre_of_mass_rule_off(model):  # noqa: F811
    """The segmentation the rule reads was built only when com_offset_penalty > 0, so with
    the centre-of-mass rule off the same-object rule silently did nothing."""
    points = box_points((0.06, 0.06, 0.05), 0.3)
    planner, before = plan(model, points, com_offset_penalty=0.0, **OFF)
    _, after = plan(model, points, com_offset_penalty=0.0, **ON)

    def contacts(grasps):
        return [planner.contact_length(g.pose, points, g.opening_width) for g in grasps[:5]]
    assert min(contacts(before)) < 0.003
    assert min(contacts(after)) >= 0.006
