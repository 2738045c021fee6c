"""HAF in the basket (issue 14, session 8): a grasp whose shorter estimated pad contact
(``HafGeometry.contact_length``) is at most ``point_contact_length`` squeezes the object out
on a sloped flank; ``point_contact_rule`` = last ranks such grasps after every grasp with a
longer contact (a hard rule, not a penalty), drop leaves them out, off (shipped) changes
nothing. Rim grasps and low objects are exempt. Seeded synthetic clouds, the shipped model,
the PG70. No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.grasp import GraspCandidate
from bin_picking.haf_grasping.planner import _point_contacts_last
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.settings import SettingsError
from test_haf_centre_of_mass import box_points
from test_haf_contact import model, open_box, plan  # noqa: F401  (the model fixture)

OFF = dict(short_contact_penalty=0.0, same_object_contact_penalty=0.0)


def candidate(score: float, point: bool) -> GraspCandidate:
    return GraspCandidate(pose=np.eye(4), opening_width=0.068, score=score, planner='haf',
                          finger_points=np.zeros((2, 3)), details={'point_contact': point})


def test_point_contacts_go_after_every_longer_contact_or_are_dropped():
    grasps = [candidate(1.0, True), candidate(0.9, False), candidate(0.8, True),
              candidate(0.2, False)]
    last = _point_contacts_last(grasps, drop=False)
    assert [g.score for g in last] == [0.9, 0.2, 1.0, 0.8]      # scores unchanged
    assert [g.score for g in _point_contacts_last(grasps, drop=True)] == [0.9, 0.2]


def test_corner_pinches_of_a_turned_cube_go_after_its_face_grasps(model):  # noqa: F811
    """A 60 mm cube turned 0.3 rad: without the rule corner pinches (shorter contact
    1-2 mm) rank among its face grasps (19 mm); with it every returned grasp before the
    first point contact touches over 2 mm, and no face grasp comes after a point contact."""
    points = box_points((0.06, 0.06, 0.05), 0.3)
    planner, before = plan(model, points, **OFF)
    _, after = plan(model, points, point_contact_rule='last', **OFF)

    def contacts(grasps):
        return [planner.contact_length(g.pose, points, g.opening_width) for g in grasps]
    shipped = contacts(before)
    first_point = next(k for k, c in enumerate(shipped) if c <= 0.002)
    assert max(shipped[first_point:]) > 0.01          # a face grasp ranked after a pinch
    flags = [g.details['point_contact'] for g in after]
    assert flags == sorted(flags)
    for grasp, contact in zip(after, contacts(after)):
        assert grasp.details['point_contact'] == (contact <= 0.002)
    assert min(contacts(after)[:6]) > 0.01


def test_a_box_wider_than_the_stroke_still_gets_its_pinches_last_none_when_dropped(
        model):  # noqa: F811
    """A 90 mm cube turned 45 deg offers corner pinches (1-2.4 mm): with last they still
    come, after the few grasps touching over 2 mm; with drop only those few are left."""
    points = box_points((0.09, 0.09, 0.05), math.pi / 4)
    _, before = plan(model, points, **OFF)
    _, after = plan(model, points, point_contact_rule='last', **OFF)
    _, dropped = plan(model, points, point_contact_rule='drop', **OFF)
    flags = [g.details['point_contact'] for g in after]
    assert any(flags) and flags == sorted(flags)
    assert not after[0].details['point_contact']
    assert dropped and len(dropped) < len(after)
    assert not any(g.details['point_contact'] for g in dropped)


def test_rim_grasps_are_exempt_unless_point_contact_rims(model):  # noqa: F811
    """An open box (inner faces not seen): its rim grasps' estimated contact is often 0.
    Exempt by default, they keep the planner's order; with point_contact_rims the rim
    grasps with a point contact go after those touching the wall over 2 mm."""
    points = open_box()
    planner, exempt = plan(model, points, point_contact_rule='last',
                           short_contact_penalty=0.0)
    _, shipped = plan(model, points, short_contact_penalty=0.0)
    _, judged = plan(model, points, point_contact_rule='last', point_contact_rims=True,
                     short_contact_penalty=0.0)
    assert all(g.details['rim_grasp'] for g in exempt[:5])
    assert not any(g.details['point_contact'] for g in exempt)
    # (a non-rim point contact ranked 9th goes beyond the ten returned)
    assert [g.score for g in exempt[:8]] == pytest.approx([g.score for g in shipped[:8]])
    flags = [g.details['point_contact'] for g in judged]
    assert any(flags) and flags == sorted(flags)
    assert planner.contact_length(judged[0].pose, points, judged[0].opening_width) > 0.002


def test_off_is_the_shipped_planner_and_adds_no_detail(model):  # noqa: F811
    points = box_points((0.06, 0.06, 0.05), 0.3)
    _, shipped = plan(model, points)
    _, off = plan(model, points, point_contact_rule='off')
    assert load_haf_settings(hand_profile='pg70').point_contact_rule == 'off'
    assert [g.score for g in off] == pytest.approx([g.score for g in shipped])
    assert all('point_contact' not in g.details for g in off)


def test_an_unknown_rule_is_refused():
    with pytest.raises(SettingsError):
        load_haf_settings(hand_profile='pg70', point_contact_rule='first')
