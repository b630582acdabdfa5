"""fastmap_ros.completion.goal_pose on tiny hand-built maps whose answers are known."""
import math
from dataclasses import replace

import numpy as np
import pytest

from fastmap_ros.completion.goal_pose import (cell_to_world, frontier_cells, geodesic, GOAL_AREA_M2, NO_FRONTIER,
                                              NOTHING_TO_REVEAL, plan_goal, SPENT_RADIUS_M, VISITED_RADIUS_M,
                                              pose_is_news, ScoreWeights, track_length, world_to_cell)
from msg_adapters import GridInfo

RES = 0.1
CHAIR = 1  # goal layer index; its label is 2
FLOOR, WALL, UNKNOWN = 1, 0, -1


def test_geodesic_goes_round_a_wall_without_cutting_corners():
    free = np.ones((5, 6), bool)
    free[1:4, 2] = False
    source = np.zeros_like(free)
    source[2, 0] = True
    d = geodesic(free, source)
    assert d[2, 1] == 1 and np.isinf(d[2, 2])
    assert math.isclose(d[0, 2], 2 + 2 ** 0.5)  # up, then diagonal round the wall's end
    assert math.isclose(d[1, 3], d[0, 3] + 1)  # no diagonal step past the wall's corner
    assert np.isinf(geodesic(free, np.zeros_like(free))).all()


def test_seen_goal_gives_a_pose_next_to_it_facing_it():
    labels = np.full((20, 20), FLOOR, np.int8)
    labels[9:11, 15:17] = 1 + CHAIR
    observed = np.ones(labels.shape, bool)
    plan = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2))
    pose = plan.pose
    assert plan.goal_seen and pose is not None
    assert labels[pose.row, pose.col] == FLOOR and observed[pose.row, pose.col]
    # the free cell within approach_m (0.5 m) of the chair nearest the robot, facing the chair (+col)
    assert pose.row in (9, 10) and pose.col == 10 and abs(pose.yaw) < 0.2
    assert math.isclose(pose.distance_m, 0.8, abs_tol=1e-6)
    near = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2),
                     weights=ScoreWeights(approach_m=0.1))
    assert near.pose.col == 14 and abs(near.pose.yaw) < 0.2
    # from the far side: the pose is on that side, facing -col
    other = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 19)).pose
    assert other.col >= 17 and abs(abs(other.yaw) - math.pi) < 0.2


def half_seen_room(likely_row=25):
    """30 x 30 floor, the left half (cols < 15) observed; the goal likely near (likely_row, 22)."""
    labels = np.full((30, 30), FLOOR, np.int8)
    observed = np.zeros(labels.shape, bool)
    observed[:, :15] = True
    likelihood = np.zeros(labels.shape, np.float32)
    likelihood[likely_row - 1:likely_row + 2, 21:24] = 0.9
    return observed, labels, likelihood


def test_unseen_goal_without_a_robot_gives_the_frontier_cell_nearest_high_likelihood():
    observed, labels, likelihood = half_seen_room()
    assert frontier_cells(observed, labels == FLOOR)[:, 14].all()
    plan = plan_goal(observed, labels, likelihood, [CHAIR], RES)
    pose = plan.pose
    assert not plan.goal_seen
    assert pose.col == 14 and abs(pose.row - 25) <= 1
    assert abs(pose.yaw) < 0.3  # facing the likely region across the frontier
    # the partial map itself (unknown cells -1, no completion) still finds the frontier
    partial = np.where(observed, labels, UNKNOWN)
    assert plan_goal(observed, partial, likelihood, [CHAIR], RES).pose.col == 14


def test_unseen_goal_with_a_robot_goes_to_the_likely_end_of_the_frontier():
    observed, labels, likelihood = half_seen_room(likely_row=25)
    onward = ScoreWeights(goal_dist=1.0)
    plan = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(15, 5), weights=onward)
    # on the likely side of the robot's row, on a shortest way from the robot to the likely region
    assert plan.pose.col == 14 and plan.pose.row >= 18
    far = plan_goal(observed, labels, half_seen_room(likely_row=4)[2], [CHAIR], RES, robot=(15, 5), weights=onward)
    assert far.pose.col == 14 and far.pose.row <= 11
    # without the onward path: the nearest frontier cell that has the region within goal_gain_radius_m
    local = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(15, 5),
                      weights=ScoreWeights(goal_dist=0.0, radius_m=0.8, gain_stat='max'))
    assert local.pose.col == 14 and local.pose.row == 16 and local.pose.gain > 0.8


def corridor(left_gain, right_gain, robot_col, length=60):
    """A 3-cell corridor, observed in the middle (cols 15..44): frontiers at both ends."""
    labels = np.full((3, length), FLOOR, np.int8)
    observed = np.zeros(labels.shape, bool)
    observed[:, 15:45] = True
    likelihood = np.zeros(labels.shape, np.float32)
    likelihood[:, :15] = left_gain
    likelihood[:, 45:] = right_gain
    return plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(1, robot_col),
                     weights=ScoreWeights(gain_m=5.0, radius_m=1.0, goal_dist=0.0, min_frontier=1, gain_stat='mean'))


def test_ranking_prefers_a_near_high_gain_frontier_over_a_far_one():
    plan = corridor(0.8, 0.8, robot_col=20)  # same gain, left one 0.5 m, right one 2.4 m away
    assert plan.pose.col == 15 and len(plan.candidates) == 2 and plan.candidates[1].col == 44
    assert plan.candidates[0].score > plan.candidates[1].score
    # gain against distance: a certain goal 1.9 m further on is worth it at gain_m = 5 m
    assert corridor(0.0, 1.0, robot_col=20).pose.col == 44
    # ... a faint one is not
    assert corridor(0.0, 0.1, robot_col=20).pose.col == 15


def test_mean_gain_prefers_likelihood_mass_to_one_likely_cell():
    labels = np.full((3, 60), FLOOR, np.int8)
    observed = np.zeros(labels.shape, bool)
    observed[:, 15:45] = True
    likelihood = np.zeros(labels.shape, np.float32)
    likelihood[1, 12] = 0.9  # left: one likely cell
    likelihood[:, 45:] = 0.5  # right: a broad, less likely region
    plans = {stat: plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(1, 30),
                             weights=ScoreWeights(gain_m=5.0, radius_m=0.5, goal_dist=0.0, min_frontier=1,
                                                  gain_stat=stat))
             for stat in ('max', 'mean')}
    assert plans['max'].pose.col == 15 and math.isclose(plans['max'].pose.gain, 0.9, abs_tol=1e-6)
    assert plans['mean'].pose.col == 44 and math.isclose(plans['mean'].pose.gain, 0.5, abs_tol=1e-6)


def _room_behind_the_far_end():
    """A corridor seen in cols 10..29 of row band 20..22; beyond its left end 10 unseen columns of
    corridor, beyond its right end a large unseen room (rows 0..42, cols 30..69); robot nearer the left."""
    labels = np.full((43, 70), WALL, np.int8)
    labels[20:23, :30] = FLOOR
    labels[:, 30:] = FLOOR
    observed = np.zeros(labels.shape, bool)
    observed[19:24, 10:30] = True
    return observed, labels, (21, 14)


def test_region_gain_weighs_the_likelihood_mass_behind_each_frontier():
    """Same likelihood per cell on both sides: the highest likelihood near each end is the same, so
    'max' takes the near end; the region gain sees a whole room behind the far end, against a short
    corridor behind the near one."""
    observed, labels, robot = _room_behind_the_far_end()
    likelihood = np.where(~observed & (labels == FLOOR), 0.5, 0.0).astype(np.float32)
    weights = ScoreWeights(gain_m=20.0, radius_m=10.0, goal_dist=0.0, min_frontier=1)
    local = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot,
                      replace(weights, radius_m=1.0, gain_stat='max'))
    region = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot, replace(weights, gain_stat='region'))
    assert local.pose.col == 10
    assert region.pose.col == 29
    # the gain is a chance: 1 - exp(-mass / GOAL_AREA_M2) of the room's mass (0.5 a cell, 0.01 m^2 a cell)
    room = region.pose.gain
    assert 0.9 < room < 1.0
    near = next(c for c in region.candidates if c.col == 10)
    behind = (~observed & (labels == FLOOR))[:, :10].sum()  # the unseen corridor left of the near end
    assert math.isclose(near.gain, 1 - math.exp(-0.5 * behind * RES ** 2 / GOAL_AREA_M2), rel_tol=1e-5)


def test_region_gain_of_a_flat_likelihood_over_sizeable_regions_gives_the_nearest_frontier():
    labels = np.full((60, 80), FLOOR, np.int8)  # unseen space of 6 m x 2 m at each end
    observed = np.zeros(labels.shape, bool)
    observed[:, 20:60] = True
    for value in (0.0, 0.002, 0.5, 1.0):  # nothing, faint, or the same everywhere
        flat = np.full(labels.shape, value, np.float32)
        pose = plan_goal(observed, labels, flat, [CHAIR], RES, (30, 30),
                         ScoreWeights(gain_m=20.0, radius_m=10.0, gain_stat='region')).pose
        assert pose.col == 20, value


def test_a_goal_pose_goes_out_again_when_it_moved_or_the_robot_arrived():
    sent = ((CHAIR,), 'exploring', 2.0, 3.0)
    assert pose_is_news(None, (CHAIR,), 'exploring', (2.0, 3.0), None, 0.5)
    assert pose_is_news(sent, (CHAIR + 1,), 'exploring', (2.0, 3.0), None, 0.5)  # another goal
    assert pose_is_news(sent, (CHAIR,), 'seen', (2.0, 3.0), None, 0.5)  # another state
    assert pose_is_news(sent, (CHAIR,), 'exploring', (2.6, 3.0), (0.0, 0.0), 0.5)  # moved 0.6 m
    # moved 0.3 m while the robot is still on its way: held back
    assert not pose_is_news(sent, (CHAIR,), 'exploring', (2.3, 3.0), (0.0, 0.0), 0.5)
    assert not pose_is_news(sent, (CHAIR,), 'exploring', (2.3, 3.0), None, 0.5)
    # ... once the robot stands at the pose sent last, the next one goes out, however near
    assert pose_is_news(sent, (CHAIR,), 'exploring', (2.3, 3.0), (2.1, 3.1), 0.5)
    # the same pose again, robot there: nothing new to send
    assert not pose_is_news(sent, (CHAIR,), 'exploring', (2.0, 3.0), (2.0, 3.0), 0.5)


def test_seen_goal_at_exactly_the_approach_distance_with_a_float32_resolution():
    """A resolution that came through an OccupancyGrid (float32) keeps the cells at approach_m."""
    labels = np.full((1, 30), FLOOR, np.int8)
    labels[0, 20] = 1 + CHAIR
    observed = np.ones(labels.shape, bool)
    res = float(np.float32(0.05))  # 0.05000000074505806
    pose = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], res, robot=(0, 0)).pose
    assert pose.col == 10  # 10 cells = 0.5 m before the chair, not 11


def test_no_free_path_no_goal_and_no_frontier():
    labels = np.full((20, 20), FLOOR, np.int8)
    labels[5:10, 5] = labels[5:10, 9] = labels[5, 5:10] = labels[9, 5:10] = WALL  # a closed box
    observed = np.zeros(labels.shape, bool)
    observed[4:11, 4:11] = True
    likelihood = np.full(labels.shape, 0.5, np.float32)
    inside = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(7, 7))
    assert inside.pose is None and inside.candidates == []  # frontiers outside, none reachable
    outside = plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(4, 4))
    assert outside.pose is not None and not (5 <= outside.pose.row <= 9 and 5 <= outside.pose.col <= 9)
    assert plan_goal(observed, labels, likelihood, [], RES, robot=(4, 4)).pose is None  # no goal
    everything = np.ones(labels.shape, bool)
    assert plan_goal(everything, labels, likelihood, [CHAIR], RES, robot=(4, 4)).pose is None
    # a seen goal the robot cannot reach: still the pose next to it
    labels[7, 7] = 1 + CHAIR
    seen = plan_goal(everything, labels, likelihood, [CHAIR], RES, robot=(1, 1))
    assert seen.goal_seen and max(abs(seen.pose.row - 7), abs(seen.pose.col - 7)) == 1


def test_cells_and_world_coordinates_round_trip_on_a_turned_grid():
    yaw = 0.7
    info = GridInfo(40, 30, 0.05, (1.0, -2.0, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)), 'map')
    x, y, heading = cell_to_world(info, 12, 7, 0.3)
    assert math.isclose(heading, 1.0)
    row, col = world_to_cell(info, x, y)
    assert math.isclose(row, 12, abs_tol=1e-9) and math.isclose(col, 7, abs_tol=1e-9)
    x0, y0, _ = cell_to_world(info, -0.5, -0.5)
    assert math.isclose(x0, 1.0, abs_tol=1e-9) and math.isclose(y0, -2.0, abs_tol=1e-9)


def _two_frontier_corridor():
    """A corridor seen in its middle, with unseen space at both ends; the robot nearer the left end."""
    labels = np.full((12, 80), FLOOR, np.int8)
    observed = np.zeros(labels.shape, bool)
    observed[:, 20:60] = True
    return observed, labels, (6, 30)


def test_a_flat_or_faint_likelihood_gives_the_nearest_frontier_as_fbe_does():
    observed, labels, robot = _two_frontier_corridor()
    fbe = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot,
                    ScoreWeights(gain_m=0.0, goal_dist=0.0)).pose
    assert fbe.col == 20  # the near (left) end
    for value in (0.0, 0.01, 0.3, 1.0):  # uninformative at any level: the same choice
        flat = np.full(labels.shape, value, np.float32)
        assert plan_goal(observed, labels, flat, [CHAIR], RES, robot).pose.col == fbe.col
    # a faint hint at the far end is not worth the detour
    faint = np.zeros(labels.shape, np.float32)
    faint[:, 60:] = 0.02
    assert plan_goal(observed, labels, faint, [CHAIR], RES, robot).pose.col == fbe.col
    # a confident one is
    sure = np.zeros(labels.shape, np.float32)
    sure[:, 60:] = 0.9
    assert plan_goal(observed, labels, sure, [CHAIR], RES, robot).pose.col == 59


def test_the_robot_keeps_its_way_unless_another_frontier_is_clearly_better():
    observed, labels, robot = _two_frontier_corridor()
    flat = np.zeros(labels.shape, np.float32)
    on_the_right = (6, 58)  # sent to the far (right) end last
    assert plan_goal(observed, labels, flat, [CHAIR], RES, robot).pose.col == 20
    kept = plan_goal(observed, labels, flat, [CHAIR], RES, robot, previous=on_the_right)
    assert kept.pose.col == 59 and kept.candidates[0] is kept.pose
    assert math.isclose(kept.pose.score, 4.0 - kept.pose.distance_m, abs_tol=1e-4)  # goal_commit_m 4 by default
    assert plan_goal(observed, labels, flat, [CHAIR], RES, robot, ScoreWeights(commit_m=0.0),
                     previous=on_the_right).pose.col == 20
    # a previous pose more than 3 m from every candidate commits to nothing
    far = (50, 40)  # 4.8 m from both ends
    assert plan_goal(observed, labels, flat, [CHAIR], RES, robot, previous=far).pose.col == 20
    # a frontier with the goal likely behind it is worth more than the way the robot was going
    sure = np.zeros(labels.shape, np.float32)
    sure[:, :20] = 0.9
    assert plan_goal(observed, labels, sure, [CHAIR], RES, robot, previous=on_the_right).pose.col == 20


def test_only_small_frontiers_left_are_still_driven_to():
    """A frontier below min_frontier cells is ignored while bigger ones exist, and is the pose when
    it is all that is left (not "nowhere to go" with unseen space in reach)."""
    labels = np.full((20, 20), FLOOR, np.int8)
    observed = np.ones(labels.shape, bool)
    observed[10, 15] = False  # one unobserved cell: a frontier of its four neighbours' free cells
    plan = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2))
    assert plan.pose is not None and not plan.goal_seen
    assert abs(plan.pose.row - 10) + abs(plan.pose.col - 15) == 1 and plan.pose.col == 14  # the near side
    observed[2:5, 0] = False  # a bigger frontier round it (rows 1-5, cols 0-1), farther from the robot
    bigger = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2)).pose
    assert bigger.col <= 1 and 1 <= bigger.row <= 5


def couch_before_the_wall(hidden_label=UNKNOWN):
    """20 x 20 room, everything observed but the strip (rows 8-12, col 18) between a couch (label of
    layer 2, cols 16-17, wrapping round the strip's ends) and the right wall: rays stop at the
    couch, so the strip stays unseen."""
    labels = np.full((20, 20), FLOOR, np.int8)
    labels[:, 19] = WALL
    labels[7:14, 16:18] = labels[7, 18] = labels[13, 18] = 1 + 2  # the couch wraps round the strip's ends
    observed = np.ones(labels.shape, bool)
    observed[8:13, 18] = False
    labels[8:13, 18] = FLOOR if hidden_label == UNKNOWN else hidden_label
    return observed, labels


def test_with_no_frontier_left_the_robot_looks_behind_furniture():
    """No frontier (the unseen strip touches no observed free cell): the pose is the reachable cell
    nearest to the space behind the couch, within 2 approach_m of it, facing it; behind a wall
    there is nothing to look at."""
    observed, labels = couch_before_the_wall()
    free = labels == FLOOR
    assert not (frontier_cells(observed, free & observed)[:, :18]).any()
    plan = plan_goal(observed, np.where(observed, labels, UNKNOWN), np.zeros(labels.shape), [CHAIR], RES,
                     robot=(10, 2))
    pose = plan.pose
    assert pose is not None and not plan.goal_seen
    assert observed[pose.row, pose.col] and labels[pose.row, pose.col] == FLOOR
    assert math.hypot(pose.row - 10, pose.col - 18) * RES <= 1.0 + 1e-6 and pose.col == 15
    assert abs(pose.yaw) < 0.6  # facing +col, towards the strip
    # a likelier part of the hidden strip pulls the pose towards it
    likelihood = np.zeros(labels.shape, np.float32)
    likelihood[12, 18] = 0.9
    toward = plan_goal(observed, np.where(observed, labels, UNKNOWN), likelihood, [CHAIR], RES, robot=(10, 2)).pose
    assert toward.row >= 11
    # the same strip behind a wall block instead of a couch: no pose
    walled = labels.copy()
    walled[walled == 1 + 2] = WALL
    assert plan_goal(observed, np.where(observed, walled, UNKNOWN), np.zeros(labels.shape), [CHAIR], RES,
                     robot=(10, 2)).pose is None


def test_a_seen_goal_behind_furniture_gets_the_nearest_reachable_cell():
    """A chair seen behind a table row (no free cell within approach_m of it by path): the pose is
    the reachable cell nearest to it, within 2 approach_m, with the plan marked goal_seen."""
    labels = np.full((20, 20), FLOOR, np.int8)
    labels[:, 19] = WALL
    labels[6:15, 14:18] = 1 + 3  # a table row four cells deep, against ...
    labels[10, 18] = 1 + CHAIR  # ... the chair between it and the wall
    labels[6:15, 18] = np.where(np.arange(6, 15) == 10, 1 + CHAIR, 1 + 3)
    observed = np.ones(labels.shape, bool)
    plan = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2))
    assert plan.goal_seen and plan.pose is not None
    assert (plan.pose.row, plan.pose.col) == (10, 13)  # 0.5 m from the chair in a straight line
    assert abs(plan.pose.yaw) < 0.2


def test_a_robot_standing_where_it_looked_behind_furniture_gets_another_pose_or_none():
    """The closer look behind the couch, once the robot was sent there and reached it, reveals
    nothing more (the strip stays unseen): the next plan is another vantage point, never within
    SPENT_RADIUS_M of one reached, and with none left the plan is empty with its reason."""
    observed, labels = couch_before_the_wall()
    partial = np.where(observed, labels, UNKNOWN)
    first = plan_goal(observed, partial, np.zeros(labels.shape), [CHAIR], RES, robot=(10, 2)).pose
    reached = (first.row, first.col)
    spent = [reached]
    for _ in range(40):  # each look reached and still unseen: another vantage point, until none is left
        again = plan_goal(observed, partial, np.zeros(labels.shape), [CHAIR], RES, robot=spent[-1], spent=spent)
        if again.pose is None:
            break
        assert all(math.hypot(again.pose.row - r, again.pose.col - c) * RES > SPENT_RADIUS_M for r, c in spent)
        spent.append((again.pose.row, again.pose.col))
    assert again.pose is None and again.reason == NO_FRONTIER and len(spent) < 40
    # standing on it without having been sent there (its own cell in visited, as the node passes it):
    # still never the robot's own cell
    standing = plan_goal(observed, partial, np.zeros(labels.shape), [CHAIR], RES, robot=reached, visited=[reached])
    assert standing.pose is None or math.hypot(standing.pose.row - reached[0],
                                               standing.pose.col - reached[1]) * RES > VISITED_RADIUS_M


def test_a_frontier_the_robot_reached_is_spent_and_the_next_one_is_sent():
    """Two pockets of unseen floor behind a wall stub, which rays from the free side never reach:
    once the robot has reached the near pocket's pose (spent), the plan drops it for the far one;
    with both spent there is nothing left to reveal, and the plan says so instead of sending the
    robot where it stands. A frontier next to cells it stood on is dropped as well."""
    observed, labels, _ = half_seen_room()
    observed[:, 15:] = True
    observed[2:4, 15] = False  # pocket A
    observed[26:28, 15] = False  # pocket B
    robot = (3, 10)
    plan = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=robot)
    near_pose = (plan.pose.row, plan.pose.col)
    assert near_pose[0] <= 5  # the near pocket first
    spent = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=near_pose, spent=[near_pose])
    assert spent.pose is not None and spent.pose.row >= 24
    assert all(math.hypot(c.row - near_pose[0], c.col - near_pose[1]) * RES > SPENT_RADIUS_M
               for c in spent.candidates)
    reached = [near_pose]
    plan = spent
    for _ in range(20):  # the far pocket's poses, each reached in turn, until nothing is left
        if plan.pose is None:
            break
        assert all(math.hypot(plan.pose.row - r, plan.pose.col - c) * RES > SPENT_RADIUS_M for r, c in reached)
        reached.append((plan.pose.row, plan.pose.col))
        plan = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=reached[-1], spent=reached)
    assert plan.pose is None and plan.reason == NOTHING_TO_REVEAL and len(reached) < 20
    stood = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=robot, visited=[near_pose])
    assert all(math.hypot(c.row - near_pose[0], c.col - near_pose[1]) * RES > VISITED_RADIUS_M
               for c in stood.candidates)


def test_a_seen_goal_reached_without_success_is_dropped_with_the_cells_joined_to_it():
    """refuted: the goal cells joined to those within 1 m of a seen pose the robot reached no longer
    count, however far the false object stretches (a smear); a separate one farther away still does."""
    labels = np.full((10, 60), FLOOR, np.int8)
    labels[4:6, 10:25] = 1 + CHAIR  # a 1.5 m "chair": a smeared false positive
    labels[4:6, 50:52] = 1 + CHAIR  # a chair 4 m farther
    observed = np.ones(labels.shape, bool)
    observed[:, 58:] = False
    first = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=(5, 5))
    assert first.goal_seen and first.pose.col < 25
    pose = (first.pose.row, first.pose.col)
    after = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=pose, refuted=[pose])
    assert after.goal_seen and after.pose.col >= 45, after.pose
    labels[4:6, 50:52] = FLOOR  # without the other chair: exploring, not the refuted one again
    alone = plan_goal(observed, labels, np.zeros(labels.shape), [CHAIR], RES, robot=pose, refuted=[pose])
    assert not alone.goal_seen and alone.pose is not None and alone.pose.col >= 55


def test_the_likelihoods_weight_wears_down_with_the_track():
    """gain_m falls linearly with the robot's track while looking (the polyline through the visited
    cells) to 0 at guided_m: a certain goal 1.9 m further on is worth the detour early in the search,
    not late in it, and past guided_m the path alone ranks, as nearest-frontier exploration."""
    labels = np.full((3, 60), FLOOR, np.int8)
    observed = np.zeros(labels.shape, bool)
    observed[:, 15:45] = True
    likelihood = np.zeros(labels.shape, np.float32)
    likelihood[:, 45:] = 1.0  # a certain goal behind the far frontier
    weights = ScoreWeights(gain_m=5.0, radius_m=1.0, goal_dist=0.0, min_frontier=1, gain_stat='mean', guided_m=6.0)

    def plan(track):  # the robot walked back and forth along row 1 and now stands at col 20
        visited = [(1, 20 + 10 * (i % 2)) for i in range(track + 1)]  # track even: it ends at col 20
        return plan_goal(observed, labels, likelihood, [CHAIR], RES, robot=(1, 20), weights=weights, visited=visited)

    # 1 m a leg; the far frontier wins while 5 m x share > 1.9 m, i.e. below 3.7 m of track
    start, early, late, past = plan(0), plan(2), plan(4), plan(8)
    assert [p.track_m for p in (start, early, late, past)] == [0.0, 2.0, 4.0, 8.0]
    assert [p.guidance for p in (start, early, late, past)] == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0])
    assert [p.pose.col for p in (start, early, late, past)] == [44, 44, 15, 15]
    assert math.isclose(early.pose.score, 5.0 * 2 / 3 - early.pose.distance_m, abs_tol=1e-4)
    # a standing robot's jitter adds nothing; a slow walk adds up
    rng = np.random.default_rng(0)
    jitter = [tuple(p) for p in (1, 20) + rng.normal(0, 0.03 / RES, (500, 2))]
    assert track_length(jitter, RES) == 0.0
    assert track_length([(1, 20 + 0.1 * i) for i in range(201)], RES) == pytest.approx(2.0)
    labels[1, 40] = 1 + CHAIR  # a chair in sight: the plan goes to it and still reports the track
    seen = plan(4)
    assert seen.goal_seen and (seen.track_m, seen.guidance) == pytest.approx((4.0, 1 / 3))
