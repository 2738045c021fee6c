"""HAF grasps whose pads touch at a point (issue 14, fifth round): the short-contact rule
(``min_contact_length``, ``short_contact_penalty``) and its exemption of rim grasps
(``rim_grasp_margin``). Seeded synthetic clouds, the shipped model, the PG70 (the cell's
hand). No ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bin_picking.haf_grasping.planner import HafPlanner
from bin_picking.haf_grasping.settings import load_haf_settings
from bin_picking.haf_grasping.svm import HafModel, default_model_path
from bin_picking.planning import PlanRequest
from test_haf_centre_of_mass import box_points, slab


# the rule as measured in docs/haf.md (the shipped default may leave it off)
RULE = dict(min_contact_length=0.006, short_contact_penalty=0.3, rim_grasp_margin=0.005)


@pytest.fixture(scope='module')
def model() -> HafModel:
    return HafModel.load(default_model_path())


def plan(model: HafModel, points: np.ndarray, **overrides):
    """The planner (shipped settings with ``overrides``) on ``points`` on a table at z = 0: the
    planner and its grasps."""
    planner = HafPlanner(load_haf_settings(hand_profile='pg70', time_budget=600.0,
                                           **overrides), model=model)
    result = planner.plan(PlanRequest(points=points, support_height=0.0,
                                      opening=planner.hand.max_opening))
    assert result.grasps, result.message
    return planner, result.grasps


def open_box(size=(0.10, 0.10, 0.05), wall: float = 0.004, yaw: float = 0.3,
             spacing: float = 0.002, seed: int = 0) -> np.ndarray:
    """An open container standing on z = 0 as a camera right above sees it: the top of its
    four walls (``wall`` thick), their outer faces and its floor inside (m, world);
    turned by ``yaw`` about z, 0.5 mm noise. Its inner faces are not seen."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    rims = [slab(-sx / 2, sx / 2, -sy / 2, -sy / 2 + wall, sz, spacing),
            slab(-sx / 2, sx / 2, sy / 2 - wall, sy / 2, sz, spacing),
            slab(-sx / 2, -sx / 2 + wall, -sy / 2, sy / 2, sz, spacing),
            slab(sx / 2 - wall, sx / 2, -sy / 2, sy / 2, sz, spacing)]
    outer = box_points(size, 0.0, spacing, seed)
    outer = outer[outer[:, 2] < sz - 0.001]          # the sides only (the top is open)
    floor = slab(-sx / 2 + wall, sx / 2 - wall, -sy / 2 + wall, sy / 2 - wall, 0.004,
                 spacing)
    cos, sin = math.cos(yaw), math.sin(yaw)
    turn = np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])
    points = np.concatenate(rims + [outer, floor]) @ turn.T
    return points + rng.normal(scale=0.0005, size=points.shape)


def is_rim(grasp, margin: float) -> bool:
    along = grasp.details['com_offset_along']
    return (not math.isnan(along)
            and along > grasp.details['closed_width'] / 2.0 + margin)


def test_point_contacts_lose_the_penalty_times_the_missing_fraction(model):
    """A 75 mm square box (wider than the 68 mm stroke: corner pinches only) turned
    0.4 rad: every grasp keeps its score minus short_contact_penalty x
    (1 - contact / min_contact_length), the shorter pad contact estimated from the points:
    corner pinches (contacts of 1-2 mm) lose most of it. Penalty 0 is the previous
    planner."""
    points = box_points((0.075, 0.075, 0.05), 0.4)
    _, before = plan(model, points, short_contact_penalty=0.0)
    planner, after = plan(model, points, **RULE)
    settings = planner.settings
    assert settings.short_contact_penalty > 0 and settings.min_contact_length > 0
    old = {tuple(np.round(g.pose[:3, 3], 6)) + tuple(np.round(g.pose[:3, 1], 4)): g
           for g in before}
    compared = short = 0
    for grasp in after:
        key = tuple(np.round(grasp.pose[:3, 3], 6)) + tuple(np.round(grasp.pose[:3, 1], 4))
        if key not in old or is_rim(grasp, settings.rim_grasp_margin):
            continue
        contact = planner.contact_length(grasp.pose, points, grasp.opening_width)
        assert grasp.details['contact_length'] == pytest.approx(contact)
        missing = max(0.0, 1.0 - contact / settings.min_contact_length)
        assert old[key].score - grasp.score == pytest.approx(
            settings.short_contact_penalty * missing, abs=1e-9)
        compared += 1
        short += missing > 0.5
    assert compared >= 3 and short >= 1


def test_a_corner_pinch_drops_out_of_the_top_grasps_of_a_box_with_faces_to_hold(model):
    """A 60 mm cube turned 0.3 rad (its faces fit the 68 mm stroke): the previous planner's
    top five grasps hold a corner pinch (a contact of 1-2 mm); with the rule a face grasp
    takes its place and every one of the five touches over at least min_contact_length."""
    points = box_points((0.06, 0.06, 0.05), 0.3)
    planner, before = plan(model, points, short_contact_penalty=0.0,
                           same_object_contact_penalty=0.0)
    _, after = plan(model, points, same_object_contact_penalty=0.0, **RULE)
    minimum = planner.settings.min_contact_length

    def contacts(grasps):
        return [planner.contact_length(g.pose, points, g.opening_width) for g in grasps[:5]]
    assert min(contacts(before)) < 0.5 * minimum
    assert min(contacts(after)) >= minimum


def test_rim_grasps_of_an_open_container_keep_their_score(model):
    """An open 100 mm container with 4 mm walls, its inner faces unseen: the pads on both
    sides of one wall have no observed inner contact (0 mm), but the container's centre
    lies beyond the pads along the closing line, so the rule leaves these rim grasps as
    they were (rim_grasp_margin); with the exemption off they lose the whole penalty."""
    points = open_box()
    _, before = plan(model, points, short_contact_penalty=0.0)
    planner, after = plan(model, points, **RULE)
    _, no_exemption = plan(model, points, **dict(RULE, rim_grasp_margin=0.1))
    margin = planner.settings.rim_grasp_margin
    old = {tuple(np.round(g.pose[:3, 3], 6)): g.score for g in before}
    rims = [g for g in after if is_rim(g, margin) and tuple(np.round(g.pose[:3, 3], 6)) in old]
    assert rims, [g.details['com_offset_along'] for g in after]
    for grasp in rims:
        assert grasp.score == pytest.approx(old[tuple(np.round(grasp.pose[:3, 3], 6))])
    # a margin beyond any wall (0.1 m): nothing is a rim grasp, the short ones lose score
    lost = [old[key] - g.score for g in no_exemption
            if (key := tuple(np.round(g.pose[:3, 3], 6))) in old]
    assert max(lost) > 0.5 * planner.settings.short_contact_penalty
