"""benchmarks/eval_goals.py: per-goal evaluation episodes of a member, and its flag check."""

import functools
import os
import subprocess
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx import maze as maze_lib
from envs_mjx.task import XYGoalTask
from cqm_jax import config as config_lib
from cqm_jax.trainer import hparams_from_config, make_train

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import eval_goals  # noqa: E402


def test_episodes_go_to_the_goal_given():
    """A fresh (untrained) member of the tiny config: the episodes are measured against the goal
    handed in, so a goal moved 100 away reads ~100 farther and is never reached; the shares lie
    in [0, 1] with success <= success_any."""
    cfg = config_lib.load_preset("tiny")
    env = envs_mjx.make(cfg.env)
    trainer = make_train(cfg, env, 1)
    m = jax.tree.map(lambda x: x[0], jax.jit(trainer.init)(jax.random.key(0)).members)
    hp = hparams_from_config(cfg)
    goal = jnp.asarray(env.final_goals[0], jnp.float32)
    far = goal.at[0].add(100.0)
    f = jax.jit(lambda g: eval_goals.goal_episodes(trainer, m, hp, jax.random.key(1), g, 8))
    near, away = jax.device_get(f(goal)), jax.device_get(f(far))
    for out in (near, away):
        assert 0.0 <= out["success"] <= out["success_any"] <= 1.0
        assert 0.0 <= out["plan_reaches"] <= 1.0
    start_to_goal = float(np.linalg.norm(np.asarray(env.final_goals[0][:2])))
    assert away["success_any"] == 0.0
    assert away["final_distance"] > 100.0 - env.horizon  # the point moves < 1 per step
    assert near["final_distance"] < start_to_goal + env.horizon
    assert away["final_distance"] > near["final_distance"] + 50.0


def test_episodes_flag_is_checked_before_anything_loads(tmp_path):
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "eval_goals.py"),
                        str(tmp_path / "no_run"), "--episodes", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and "--episodes" in r.stderr and "0" in r.stderr, r.stderr


def test_buffer_visits_counts_filled_episodes_entering_each_disc():
    obs = np.zeros((4, 3, 6), np.float32)
    obs[0, 2, :2] = (10.0, 0.0)  # episode 0 ends in goal 0's disc
    obs[1, 1, :2] = (0.0, 10.4)  # episode 1 passes through goal 1's disc
    obs[3, 0, :2] = (10.0, 0.0)  # slot 3 is not filled
    goals = np.array([[10.0, 0.0], [0.0, 10.0]], np.float32)
    within = lambda r: functools.partial(XYGoalTask.goal_reached,  # the envs' own predicate
                                         types.SimpleNamespace(xy=XYGoalTask.xy, goal_radius=r))
    np.testing.assert_allclose(eval_goals.buffer_visits(obs, 3, goals, within(0.5)), [1 / 3, 1 / 3])
    np.testing.assert_allclose(eval_goals.buffer_visits(obs, 3, goals, within(0.3)), [1 / 3, 0.0])
    np.testing.assert_allclose(eval_goals.buffer_visits(obs, 0, goals, within(0.5)), [0.0, 0.0])


def test_path_goals_follow_the_shortest_cell_path():
    """PointNMaze's U: 2 goals a cell from the start to the final goal's cell, half a cell
    (2 units) apart, the final goal's x-y last, its other entries kept; 0 a cell is refused."""
    env = envs_mjx.make("PointNMaze")
    final = np.asarray(env.final_goals[0], np.float32).copy()
    final[2] = 0.5
    goals, xy = eval_goals.path_goals(env.spec, final, 2)
    n_cells = len(maze_lib.shortest_cell_path(env.spec)) - 1
    assert goals.shape == (2 * n_cells, final.shape[0]) and xy.shape == (2 * n_cells, 2)
    np.testing.assert_allclose(xy[-1], final[:2])
    np.testing.assert_allclose(np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], xy]), axis=0), axis=1),
                               env.spec.scale / 2)
    np.testing.assert_allclose(goals[:, 2], 0.5)
    assert bool(jnp.all(env.in_free_space(jnp.asarray(xy))))  # every point off the walls
    with pytest.raises(ValueError, match="along_path"):
        eval_goals.path_goals(env.spec, final, 0)
