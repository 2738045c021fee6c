"""LoCoMo's finger margin (``finger_margin``): the open fingers, swept to the pre-grasp, are
checked against the observed cloud as boxes grown by the margin (issue 14, session 8: the
fingertips met top edges the simulated Kinect had dropped a few mm from the cloud).
Grasp frame: +z the approach, +y the closing axis; cloud frame z up, metres."""
from __future__ import annotations

import numpy as np
import pytest

from bin_picking.locomo_grasping import synthetic
from bin_picking.locomo_grasping.pairing import Hypotheses
from bin_picking.locomo_grasping.planner import _take, LocomoPlanner
from bin_picking.locomo_grasping.settings import load_locomo_settings
from bin_picking.planning import PlanRequest

DOWN = np.diag([1.0, -1.0, -1.0])     # approach straight down, closing along -y of the cloud


def _one_hypothesis(centre, width: float) -> Hypotheses:
    """One straight-down hypothesis with its TCP at ``centre`` (m) closing on ``width`` m."""
    zeros = np.zeros(1)
    return Hypotheses(first=zeros.astype(int), second=zeros.astype(int) + 1,
                      centre=np.asarray(centre, dtype=float)[None], rotation=DOWN[None],
                      width=np.array([width]), probability=np.zeros((1, 2)), ranking=zeros,
                      score=np.ones(1), tilt=zeros)


def _patch(centre, size: float = 0.012, spacing: float = 0.001) -> np.ndarray:
    """A level square of points (a top surface), ``size`` m wide, centred at ``centre``."""
    ticks = np.arange(-size / 2, size / 2 + 1e-9, spacing)
    x, y = np.meshgrid(ticks, ticks, indexing='ij')
    return np.column_stack([x.ravel() + centre[0], y.ravel() + centre[1],
                            np.full(x.size, centre[2])])


def _free(margin: float, gap: float, pad_side: bool = True, inside: bool = False,
          width: float = 0.02) -> bool:
    """Whether the hypothesis is collision free with a top surface ``gap`` m beside the
    outer face of the +y finger (cloud frame: the finger's outer face at y = -(opening / 2
    + thickness)), level with the fingertip's path, under the swept finger; ``inside``: the
    surface's edge ``gap`` m from that finger's pad face, between the pads, instead; the
    hypothesis closes on ``width`` m (opened to width + 2 finger_clearance, at most the
    stroke)."""
    planner = LocomoPlanner(load_locomo_settings(finger_margin=margin,
                                                 finger_margin_pad_side=pad_side, threads=1))
    hand, s = planner.hand, planner.settings
    opening = min(width + 2 * s.finger_clearance, hand.max_opening)
    tcp = np.array([0.0, 0.0, 0.05])
    # the grasp frame's +y is the cloud's -y (DOWN): that finger's outer face
    outer = -(opening / 2 + hand.finger_thickness)
    # a 12 mm patch whose nearest edge is ``gap`` beyond the outer face, at the TCP's height
    # (the fingertips pass it on the approach)
    patch = _patch((0.0, outer - gap - 0.006, tcp[2]))
    if inside:
        # a 4 mm strip whose edge is ``gap`` inside the pad face (at y = -opening / 2)
        patch = _patch((0.0, -opening / 2 + gap + 0.002, tcp[2]), size=0.004)
    # the object between the fingers (so that the cloud is not only the patch)
    middle = _patch((0.0, 0.0, tcp[2] - 0.005), size=0.01)
    cloud = np.vstack([patch, middle])
    stats = {}
    free = planner._collision_free(_one_hypothesis(tcp, width), cloud, hand.max_opening,
                                   None, 0.0, 1e9, stats, support_height=None)
    return free.size == 1


def test_a_top_edge_beside_the_finger_refuses_the_grasp_only_with_a_margin():
    # 2 mm beside the finger: the exact boxes pass it, fingers grown by 4 mm do not
    assert _free(0.0, 0.002)
    assert not _free(0.004, 0.002)
    # 8 mm beside: free either way (the margin is not a blanket refusal)
    assert _free(0.0, 0.008)
    assert _free(0.004, 0.008)


def test_the_margin_does_not_grow_the_fingers_against_the_support_plane():
    # the fingertips 1 mm above the support's clearance: free with a 5 mm margin (the support
    # test keeps the exact boxes), refused 1 mm lower
    planner = LocomoPlanner(load_locomo_settings(finger_margin=0.005, threads=1))
    hand, s = planner.hand, planner.settings
    support = 0.0
    tcp_z = support + s.support_clearance + hand.fingertip_z + 0.001
    cloud = _patch((0.0, 0.0, tcp_z - 0.005), size=0.01)
    for lower, expected in ((0.0, 1), (0.002, 0)):
        free = planner._collision_free(_one_hypothesis((0.0, 0.0, tcp_z - lower), 0.01),
                                       cloud, hand.max_opening, None, 0.0, 1e9, {},
                                       support_height=support)
        assert free.size == expected


@pytest.mark.parametrize('margin', [0.0, 0.003])
def test_the_margin_is_a_declared_setting_in_range(margin):
    assert load_locomo_settings(finger_margin=margin).finger_margin == margin


def test_without_the_pad_side_the_pad_faces_are_not_grown():
    # an edge 2 mm inside the pad face (closer than finger_clearance to the pad): the exact
    # boxes pass it, grown pad faces refuse it (8 mm of pad clearance: room for 3 mm),
    # the outer-only margin passes it
    assert _free(0.0, 0.002, inside=True)
    assert not _free(0.003, 0.002, pad_side=True, inside=True)
    assert _free(0.003, 0.002, pad_side=False, inside=True)
    # outside the finger the outer-only margin still refuses (the box grows outwards by it)
    assert not _free(0.004, 0.002, pad_side=False)
    assert _free(0.004, 0.006, pad_side=False)


def test_grasps_opened_to_the_stroke_keep_their_pad_clearance():
    # closing on 57 mm the PG70 opens its 68 mm stroke: 5.5 mm per side, less than
    # min_finger_clearance (5 mm) plus a 3 mm margin, so its pad faces are not grown; a
    # 20 mm grasp (8 mm per side) has them grown
    assert _free(0.003, 0.002, inside=True, width=0.057)
    assert not _free(0.003, 0.002, inside=True, width=0.02)
    # the outer faces are grown either way
    assert not _free(0.003, 0.002, width=0.057)


def test_a_plan_falls_back_to_the_exact_fingers_when_nothing_clears_the_margin(monkeypatch):
    # a lying cylinder on the table (seeded): the exact fingers are checked first, the grown
    # ones on the exact fingers' free hypotheses only; made to refuse every hypothesis, the
    # grown fingers leave the plan the exact fingers' grasps, and it says it fell back
    scene = synthetic.single_view_on_table('lying_cylinder', 0.015, seed=0)
    request = PlanRequest(scene['points'], support_height=0.0)
    exact = LocomoPlanner(load_locomo_settings(finger_margin=0.0, threads=1)).plan(request)
    assert exact.grasps
    planner = LocomoPlanner(load_locomo_settings(finger_margin=0.003, threads=1))
    original = planner._collision_free
    calls = []

    def refuse_with_margin(hyp, *args, finger_margin=None, **kwargs):
        calls.append((finger_margin, hyp.score.size))
        if finger_margin is None:       # the setting's margin
            return np.zeros(0, dtype=np.intp)
        return original(hyp, *args, finger_margin=finger_margin, **kwargs)

    monkeypatch.setattr(planner, '_collision_free', refuse_with_margin)
    result = planner.plan(request)
    assert [margin for margin, _ in calls] == [0.0, None]
    # the second check sees only the best finger_margin_hypotheses of the exact fingers'
    # free hypotheses
    free = result.extras['stats']['collision_free']
    assert calls[1][1] == min(free, planner.settings.finger_margin_hypotheses) < calls[0][1]
    assert result.extras['stats']['finger_margin_free'] == 0
    assert [g.pose.tolist() for g in result.grasps] == [g.pose.tolist() for g in exact.grasps]
    # with the real grown fingers the plan prefers their grasps: every returned grasp is
    # among the grown fingers' free hypotheses, and none needs the fallback
    planner = LocomoPlanner(load_locomo_settings(finger_margin=0.003, threads=1))
    grown = planner.plan(request)
    assert grown.grasps and 'finger_margin_dropped' not in grown.extras['stats']
    assert grown.extras['stats']['finger_margin_free'] > 0
    # without a margin there is one check only
    plain = LocomoPlanner(load_locomo_settings(finger_margin=0.0, threads=1))
    plain_calls = []
    plain_original = plain._collision_free
    monkeypatch.setattr(plain, '_collision_free',
                        lambda *a, finger_margin=None, **k: plain_calls.append(finger_margin)
                        or plain_original(*a, finger_margin=finger_margin, **k))
    plain.plan(request)
    assert plain_calls == [0.0]


@pytest.mark.parametrize('seed', [0, 1])
def test_the_grown_fingers_answer_the_same_on_the_exact_checks_kept_grid(seed):
    # a box and a can on a floor, 2,000 seeded hypotheses: the grown fingers' check of the
    # exact fingers' free hypotheses on the first call's grid (``shared``) equals a check on
    # a grid of its own
    rng = np.random.default_rng(seed)
    spacing = 0.003
    cloud = np.vstack([synthetic.plane(0.3, 0.2, spacing),
                       synthetic.box((0.04, 0.04, 0.05), spacing, centre=(0.1, 0.0, 0.025)),
                       synthetic.cylinder(0.03, 0.07, spacing, centre=(-0.06, 0.03, 0.035))])
    count = 2000
    centre = cloud[rng.integers(0, len(cloud), count)] + rng.normal(0.0, 0.02, (count, 3))
    centre[:, 2] = np.abs(centre[:, 2]) + 0.03
    yaw = rng.uniform(0.0, np.pi, count)
    rotation = np.array([[[np.cos(a), np.sin(a), 0.0], [np.sin(a), -np.cos(a), 0.0],
                          [0.0, 0.0, -1.0]] for a in yaw])
    zeros = np.zeros(count)
    hyp = Hypotheses(first=zeros.astype(int), second=zeros.astype(int) + 1, centre=centre,
                     rotation=rotation, width=rng.uniform(0.005, 0.065, count),
                     probability=np.zeros((count, 2)), ranking=zeros,
                     score=np.sort(rng.uniform(0, 1, count))[::-1], tilt=zeros)
    planner = LocomoPlanner(load_locomo_settings(finger_margin=0.003, num_hypotheses=100000,
                                                 threads=1))
    stroke = planner.hand.max_opening
    shared = {}
    free = planner._collision_free(hyp, cloud, stroke, None, 0.0, 1e9, {}, support_height=0.0,
                                   finger_margin=0.0, shared=shared)
    assert 'grid' in shared and 20 < free.size < count
    sub = _take(hyp, free)
    kept = planner._collision_free(sub, cloud, stroke, None, 0.0, 1e9, {}, support_height=0.0,
                                   shared=shared)
    own = planner._collision_free(sub, cloud, stroke, None, 0.0, 1e9, {}, support_height=0.0)
    np.testing.assert_array_equal(kept, own)
    assert 0 < kept.size < free.size
