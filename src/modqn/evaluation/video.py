"""Episode videos like the paper's demos: the map, the agent's view and live decision values."""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import numpy as np

from modqn.config import ConfigError, check_count, check_priorities
from modqn.envs.cleaner.viewer import compose_frame
from modqn.evaluation.rollouts import Trace, trace_episode
from modqn.host.checkpoint import make_file_folder

VIDEO_SUFFIXES = (".mp4", ".gif")


def run_trace(
    run, priorities, seed_index: int = 0, episode: int = 0, max_steps: int | None = None
) -> Trace:
    """Trace evaluation episode `episode` of seed `seed_index` of a loaded run."""
    seeds = len(run.seeds)
    if not 0 <= seed_index < seeds:
        raise ConfigError(f"seed_index: {seed_index} not in 0..{seeds - 1} ({run.path})")
    check_count(episode, "episode", 0)
    config = run.config
    return trace_episode(
        jax.tree.map(lambda x: x[seed_index], run.params),
        config.network,
        check_priorities(priorities, "priorities", run.spec.objectives if run.spec else None),
        episode=episode,
        eval_seed=config.eval.seed,
        max_steps=max_steps or config.eval.max_steps,
        use_decision_values=config.train.decision_values,
        mu_scale=config.train.mu_scale,
        env=config.env,
        epsilon=config.eval.epsilon,
    )


def truncate_trace(trace: Trace, steps: int) -> Trace:
    """The first `steps` steps of a trace."""
    return trace._replace(
        states=jax.tree.map(lambda x: x[:steps], trace.states),
        observations=trace.observations[:steps],
        actions=trace.actions[:steps],
        decision_values=trace.decision_values[:steps],
        rewards=trace.rewards[:steps],
    )


def trace_frames(trace: Trace, size: int = 300) -> list[np.ndarray]:
    """One RGB frame per step: map with decision-value bars beside the agent's 50x50 view."""
    frames = []
    for t in range(len(trace.actions)):
        state = jax.tree.map(lambda x, t=t: x[t], trace.states)
        frames.append(
            compose_frame(
                state, trace.observations[t], trace.decision_values[t], trace.priorities, size=size
            )
        )
    return frames


def write_video(frames: list[np.ndarray], out: Path, fps: int = 20) -> Path:
    """Write frames as .mp4 (imageio-ffmpeg, H.264) or .gif (pillow)."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ConfigError(f"out: video must end in .mp4 or .gif, got {out.name!r}")
    if not frames:
        raise ConfigError("write_video: no frames to write")
    check_count(fps, "fps")
    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            out, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0
        )
    else:
        # imageio starts ffmpeg with fork and exec at once, which is safe beside JAX's threads
        # (Python warns about any fork in a multithreaded process).
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
            )
            with imageio.get_writer(
                out,
                format="FFMPEG",
                fps=fps,
                codec="libx264",
                macro_block_size=2,
                pixelformat="yuv420p",
            ) as writer:
                for frame in frames:
                    writer.append_data(frame)
    return out


def render_episode(
    run,
    priorities,
    out: Path,
    seed_index: int = 0,
    episode: int = 0,
    max_steps: int = 1000,
    fps: int = 20,
    size: int = 300,
) -> Path:
    """Play evaluation episode `episode` greedily under `priorities` and write it as a video."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"out: video must end in .mp4 or .gif, got {out.name!r}")
    check_count(max_steps, "max_steps")
    make_file_folder(out, "out", create=False)  # before the episode is played
    priorities = (1.0, 1.0, 1.0) if priorities is None else priorities
    trace = run_trace(run, priorities, seed_index, episode, max_steps)
    return write_video(trace_frames(trace, size), out, fps)
