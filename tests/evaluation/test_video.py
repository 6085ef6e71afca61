"""Episode videos: frames with the map, the agent's view and decision-value bars."""

from pathlib import Path

import jax
import numpy as np
import pytest
from PIL import Image

from modqn.agent.networks import make_network
from modqn.config import Config, ConfigError
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.evaluation.video import render_episode, run_trace, trace_frames, write_video
from modqn.host.checkpoint import Run

CONFIG = Config.smoke()


def fake_run():
    net = make_network(CONFIG.network, CLEANER_SPEC)
    params = jax.jit(jax.vmap(net.init))(jax.random.split(jax.random.key(2), 2))
    return Run(Path("x"), CONFIG, (0, 1), params, "best", spec=CLEANER_SPEC)


def test_short_gif_has_expected_frames_and_size(tmp_path):
    # (1, 1, 1) for the smoke preset's evaluation length: the reproduction's trace program.
    steps = CONFIG.eval.max_steps
    out = render_episode(
        run := fake_run(),
        (1, 1, 1),
        tmp_path / "ep.gif",
        seed_index=1,
        episode=1,
        max_steps=steps,
        size=100,
    )
    # The frames of the traced episode (the map with its bars beside the agent's view, whose
    # composition tests/envs/cleaner/test_viewer.py checks), written without loss.
    expected = trace_frames(run_trace(run, (1, 1, 1), 1, 1, steps), size=100)
    with Image.open(out) as gif:
        assert gif.n_frames == steps
        assert gif.size == (200, 100)  # map beside the agent's view
        for t in range(steps):
            gif.seek(t)
            np.testing.assert_array_equal(np.asarray(gif.convert("RGB")), expected[t], f"{t}")
    assert not np.array_equal(expected[0], expected[-1])  # the agent moved


def test_mp4_and_bad_suffix(tmp_path):
    frames = [np.full((100, 200, 3), i * 20, np.uint8) for i in range(5)]
    out = write_video(frames, tmp_path / "v.mp4", fps=10)
    assert out.stat().st_size > 0
    import imageio.v2 as imageio

    with imageio.get_reader(out) as reader:
        assert reader.get_meta_data()["size"] == (200, 100)
    with pytest.raises(ConfigError, match=r"\.mp4 or \.gif"):
        render_episode(fake_run(), (1, 1, 1), tmp_path / "ep.avi")
    with pytest.raises(ConfigError, match="seed_index"):
        render_episode(fake_run(), (1, 1, 1), tmp_path / "ep.gif", seed_index=5)
    with pytest.raises(ConfigError, match="max_steps: must be positive, got 0"):
        render_episode(fake_run(), (1, 1, 1), tmp_path / "ep.gif", max_steps=0)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match=r"out: .*file is a file, not a folder"):
        render_episode(fake_run(), (1, 1, 1), tmp_path / "file" / "ep.gif")
    with pytest.raises(ConfigError, match=r"out: the folder .*no/such does not exist"):
        render_episode(fake_run(), (1, 1, 1), tmp_path / "no" / "such" / "ep.gif")
    assert not (tmp_path / "no").exists()
    with pytest.raises(ConfigError, match="is a folder, not a file name"):
        (tmp_path / "dir.gif").mkdir()
        render_episode(fake_run(), (1, 1, 1), tmp_path / "dir.gif")
