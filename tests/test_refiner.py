"""The CasADi refiner's QP: split into independent blocks for large teams (and a pile-up
that DAQP cannot take), half-planes that outlast the round in which their pair came
close, and a large team's segment through a gap held off both sides at once."""

from __future__ import annotations

import numpy as np

from eflux_core.inputs import scenario
from eflux_core.numerics.geometry import World
from eflux_plugins import casadi_refiner as refiner


def team_problem(count: int, size: float = 4.0):
    """`count` robots as a grid in an open room with a block beside their way."""
    return scenario.loads(
        'name = "open-room"\n[workspace]\nsize = [30.0, 30.0]\n'
        '[[obstacles]]\nid = "block"\nrectangle = { center = [15.0, 17.6], size = [1.0, 0.6] }\n'
        f'[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "grid"\n'
        f'size = {size}\ncount = {count}\n[task]\nstart = [6.0, 15.0]\ngoal = [24.0, 15.0]\n')


def crowded_plan(problem, stations: int = 12, seed: int = 3) -> np.ndarray:
    """The grid carried across the room, jostled so that neighbours come too close and
    some robots touch the block."""
    rng = np.random.default_rng(seed)
    start = problem.start_positions()
    shift = np.linspace(0.0, 18.0, stations)
    x = start[None] + np.stack([shift, np.zeros(stations)], -1)[:, None, :]
    x[1:-1] += rng.normal(0.0, 0.06, x[1:-1].shape)
    return x


def test_a_large_team_s_qp_in_blocks_is_the_whole_qp():
    """Above DENSE_PAIRS robots the QP is solved in blocks of rows that share variables:
    no row reaches outside its block and the objective is separable, so the blocks'
    solutions together are the whole QP's solution (to OSQP's tolerance)."""
    problem = team_problem(64)
    x = crowded_plan(problem)
    params = problem.params.refine
    active = np.ones(x.shape[:2], dtype=bool)
    active[0] = active[-1] = False
    rows = refiner.Constraints.linearize(x, World(problem.workspace, problem.obstacles),
                                         problem.team, params, active)
    assert rows.count > 50
    qp = refiner._Problem.assemble(x, x, rows, params, active)
    blocks = list(qp.blocks())
    assert len(blocks) >= x.shape[0] - 2  # one or more per moving station
    seen = np.concatenate([r for _, r in blocks])
    assert sorted(seen) == list(range(len(qp.lba)))  # every row in exactly one block
    for variables, constraints in blocks:  # a block's rows use its variables only
        assert np.isin(qp.c_idx[np.isin(qp.r_idx, constraints)], variables).all()
    split, status = refiner.solve(x, x, rows, params, active)
    whole, whole_status = qp.solve_block(*qp.whole(), params.max_iterations * 20)
    out = x.reshape(-1).copy()
    out[qp.free] = whole[:qp.n_x]
    assert status == whole_status == "solved"
    assert np.abs(split - out.reshape(x.shape)).max() < 5e-3
    assert np.abs(split - x).max() > 0.01  # the solve moved robots


def test_a_pair_that_came_close_keeps_its_half_plane_after_it_has_moved_apart():
    """A pair remembered from the round before gets its row along that segment although
    it now stands a metre apart; without the memory it gets none (and the next solve, free
    of it, could take the pair back where it collided). The keys a round hands on name
    the pairs close in it."""
    problem = team_problem(2)
    x = np.array([[[6.0, 15.0], [6.0, 16.0]],
                  [[7.0, 15.0], [7.0, 16.0]],
                  [[8.0, 15.0], [8.0, 16.0]]])
    params = problem.params.refine
    active = np.zeros((3, 2), dtype=bool)
    active[1] = True
    world = World(problem.workspace, problem.obstacles)

    def pair_rows(remembered):
        rows = refiner.Constraints.linearize(x, world, problem.team, params, active, remembered)
        pairs = (rows.rows.cols >= 0).all(axis=1)
        return [list(cols) for cols in rows.rows.cols[pairs]], rows.pair_keys

    assert pair_rows(None)[0] == []
    n = 2
    segment_one = np.array([(1 * n + 0) * n + 1])  # segment 1, pair (r1, r2)
    found, keys = pair_rows(segment_one)
    assert len(found) == 1  # at station 1 only: station 2 is the goal and stays fixed
    assert found[0] == [refiner.Constraints((3, 2)).index(1, r, a) for r in (0, 1) for a in (0, 1)]
    assert list(keys) == []  # the keys name the pairs close now: a memory lasts a round
    close = x.copy()
    close[1, 1] = [7.0, 15.4]  # 0.4 m from r1: rows along both its segments
    rows = refiner.Constraints.linearize(close, world, problem.team, params, active)
    assert list(rows.pair_keys) == [(0 * n + 0) * n + 1, (1 * n + 0) * n + 1]


def test_a_large_team_s_segment_through_a_gap_gets_a_half_plane_from_either_side():
    """A robot's segment through a 0.6 m gap between two blocks (r + δ = 0.25 m each
    side), 0.24 m from the south one: its rows name the south block alone for a small
    team, both blocks for a large one (every part near a segment), and the solve leaves
    it clear of both."""
    problem = scenario.loads(
        'name = "gap"\n[workspace]\nsize = [12.0, 8.0]\n'
        '[[obstacles]]\nid = "south"\nrectangle = { center = [6.0, 2.0], size = [0.4, 4.0] }\n'
        '[[obstacles]]\nid = "north"\nrectangle = { center = [6.0, 6.3], size = [0.4, 3.4] }\n'
        '[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "line"\n'
        'size = 1.0\ncount = 2\n[task]\nstart = [2.0, 4.24]\ngoal = [10.0, 4.24]\n')
    world = World(problem.workspace, problem.obstacles)
    way = np.array([[2.0, 4.24], [4.5, 4.24], [7.5, 4.24], [10.0, 4.24]])
    x = np.stack([way, np.tile([1.0, 7.0], (4, 1))], axis=1)  # r2 stands aside
    moving = np.zeros((3, 2), dtype=bool)
    moving[:, 0] = True
    clearance = problem.team.clearance + refiner.CLEARANCE_SLACK
    reach = problem.params.refine.repulsion_range
    rows = refiner.Constraints(x.shape[:2])
    nearest, _ = rows._obstacles(x, world, clearance, reach, moving, every_part=False)
    assert set(np.sign(nearest.coef[:, 1])) == {1.0}  # the south block's alone
    every, _ = rows._obstacles(x, world, clearance, reach, moving, every_part=True)
    assert set(np.sign(every.coef[:, 1])) == {1.0, -1.0}  # up off the south, down off the north
    active = np.zeros(x.shape[:2], dtype=bool)
    active[1:3, 0] = True
    both = refiner.Constraints(x.shape[:2])
    both.rows, both.repulsion = refiner.Rows.of(every), refiner.Rows.of()
    moved, status = refiner.solve(x, x, both, problem.params.refine, active)
    assert status == "solved"
    assert world.segment_clearance(moved[:-1, 0], moved[1:, 0])[0].min() >= \
        problem.team.clearance


def test_a_team_piled_up_at_a_station_is_refined_without_running_out_of_memory():
    """100 robots of a degenerate candidate piled within 0.3 m at one station: every pair
    is close, so that station's block has some 5,000 rows, beyond what the dense DAQP
    takes (at 256 robots it ran out of memory); it goes to OSQP, and the solve returns
    finite positions that spread the pile."""
    problem = team_problem(100, size=5.0)
    rng = np.random.default_rng(5)
    start = problem.start_positions()
    x = np.stack([start, 15.0 + rng.uniform(-0.15, 0.15, start.shape),
                  start + [18.0, 0.0]])
    params = problem.params.refine
    active = np.zeros(x.shape[:2], dtype=bool)
    active[1] = True
    rows = refiner.Constraints.linearize(x, World(problem.workspace, problem.obstacles),
                                         problem.team, params, active)
    qp = refiner._Problem.assemble(x, x, rows, params, active)
    assert max(len(v) for v, _ in qp.blocks()) > refiner.DAQP_VARIABLES
    moved, status = refiner.solve(x, x, rows, params, active)
    assert np.isfinite(moved).all()
    pile = moved[1]
    spread = np.linalg.norm(pile - pile.mean(axis=0), axis=1).max()
    assert spread > 0.3  # the trust region lets each robot move 0.3 m; the pile opens up
