"""The live window: scripted keys on the dummy SDL driver, and the headless message."""

from pathlib import Path

import jax
import numpy as np
import pytest

from modqn.agent.networks import make_network
from modqn.apps.play import PlayError, PlaySession, check_display, play
from modqn.config import Config
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.host.checkpoint import Run

CONFIG = Config.smoke()


def fake_run():
    net = make_network(CONFIG.network, CLEANER_SPEC)
    params = jax.jit(jax.vmap(net.init))(jax.random.split(jax.random.key(5), 1))
    return Run(Path("x"), CONFIG, (0,), params, "best", spec=CLEANER_SPEC)


def test_headless_gives_a_clear_error(monkeypatch):
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(PlayError, match="no display: modqn play needs a screen"):
        check_display()
    with pytest.raises(PlayError, match="modqn render"):
        play(object())  # refused before the run is even looked at


def test_keys_change_priorities():
    session = PlaySession(fake_run(), priorities=np.array([1.0, 1.0, 1.0]))  # any sequence
    for key in ["2", "down", "down", "3", "0", "1", "up"]:
        assert session.handle_key(key)
    np.testing.assert_allclose(session.priorities, [1.1, 0.8, 0.0])
    session.handle_key("3")
    session.handle_key("0")
    assert session.priorities[2] == 1.0
    assert not session.handle_key("escape")
    session.handle_key("space")
    time = int(session.state.time)
    session.advance()
    assert int(session.state.time) == time  # paused
    session.handle_key("r")
    assert session.episode == 1


def test_a_few_frames_on_the_dummy_driver(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    session = play(fake_run(), priorities=(1, 1, 1), fps=1000, max_frames=4, keys=["1", "0", "r"])
    assert session.priorities[0] == 0.0
    assert session.episode == 1 and int(session.state.time) == 2  # r before frame 3
    assert session.frame().shape == (300, 600, 3)
    assert any("(off)" in line for line in session.status_lines())


def test_the_session_plays_the_evaluations_episode_under_unchanged_priorities():
    import dataclasses

    from modqn.evaluation.rollouts import trace_episode

    # A large mu makes the keys choose most actions: the session must draw the same ones.
    config = CONFIG.replace(train=dataclasses.replace(CONFIG.train, mu_scale=100.0))
    run = dataclasses.replace(fake_run(), config=config)
    priorities = (1.0, 0.5, 0.2)
    trace = trace_episode(
        jax.tree.map(lambda x: x[0], run.params),
        config.network,
        priorities,
        episode=0,
        eval_seed=config.eval.seed,
        max_steps=60,
        use_decision_values=config.train.decision_values,
        mu_scale=config.train.mu_scale,
        env=config.env,
    )
    session = PlaySession(run, priorities=priorities)
    positions, dirt = [], []
    for _ in range(len(trace.actions)):
        positions.append(np.asarray(session.state.agent_pos))
        dirt.append(np.asarray(session.state.dirt))
        session.advance()
    assert len(trace.actions) == 60 and len(set(trace.actions.tolist())) == 3
    np.testing.assert_array_equal(np.stack(positions), np.asarray(trace.states.agent_pos))
    np.testing.assert_array_equal(np.stack(dirt), np.asarray(trace.states.dirt))
