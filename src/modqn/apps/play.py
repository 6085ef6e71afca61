"""A live window: change the objectives' priorities while a trained agent runs.

Keys: 1/2/3 select collision avoidance / cleaning / recharging; up/down change the selected
priority by 0.1; 0 switches the selected module off (again: back to 1); r starts the next
evaluation layout; space pauses; escape or q quits. Each step draws the evaluation's keys, so
until a priority changes the window plays the episode that `modqn evaluate` and `modqn render`
play with the same priorities.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from modqn.config import check_priorities
from modqn.envs.cleaner.constants import OBJECTIVE_NAMES
from modqn.envs.cleaner.viewer import compose_frame
from modqn.evaluation.rollouts import bound_env, episode_keys
from modqn.policy import MODQNPolicy

STEP = 0.1
LEGEND = ("1/2/3 select  up/down weight  0 module off/on", "r next layout  space pause  esc quit")


class PlayError(RuntimeError):
    """The live window cannot open (e.g. no display)."""


def check_display() -> None:
    """Raise PlayError on a headless machine (no DISPLAY/WAYLAND_DISPLAY, no SDL driver set)."""
    if not (
        os.environ.get("DISPLAY")
        or os.environ.get("WAYLAND_DISPLAY")
        or os.environ.get("SDL_VIDEODRIVER")
    ):
        raise PlayError("no display: modqn play needs a screen; use modqn render to write a video")


class PlaySession:
    """The state of a live session: priorities, the running episode, pause; no pygame here."""

    def __init__(self, run, priorities=None, seed_index: int = 0, episode: int = 0):
        if run.config.env.id != "cleaner-v0":
            raise PlayError(f"{run.path}: modqn play shows Cleaner runs, not {run.config.env.id}")
        self.policy = MODQNPolicy(run, seed_index=seed_index)
        self.env, self.env_params, _ = bound_env(run.config.env)
        self.eval_seed = run.config.eval.seed
        self.priorities = np.array(
            check_priorities((1.0, 1.0, 1.0) if priorities is None else priorities)
        )
        self.selected, self.paused, self.episode = 0, False, episode - 1
        self._step = jax.jit(self.env.step)
        self._reset = jax.jit(self.env.reset)
        self.next_episode()

    def next_episode(self) -> None:
        """Start the next layout of the shared evaluation sequence."""
        self.episode += 1
        reset_keys, step_roots = episode_keys(self.eval_seed, self.episode + 1)
        self.obs, self.state = self._reset(reset_keys[self.episode], self.env_params)
        self.step_root, self.returns = step_roots[self.episode], np.zeros(3)
        self.decision_values = np.zeros(3)

    def handle_key(self, name: str) -> bool:
        """Apply one key (pygame key name); False means quit."""
        if name in ("escape", "q"):
            return False
        if name in ("1", "2", "3"):
            self.selected = int(name) - 1
        elif name == "up":
            self.priorities[self.selected] = round(self.priorities[self.selected] + STEP, 6)
        elif name == "down":
            self.priorities[self.selected] = max(
                0.0, round(self.priorities[self.selected] - STEP, 6)
            )
        elif name == "0":
            self.priorities[self.selected] = 0.0 if self.priorities[self.selected] > 0 else 1.0
        elif name == "r":
            self.next_episode()
        elif name == "space":
            self.paused = not self.paused
        return True

    def advance(self) -> None:
        """One greedy step under the current priorities (a new layout when the episode ends)."""
        if self.paused:
            return
        # The evaluation's keys of this step (mu, then the env's): under priorities left as
        # they were, the episode is the one `modqn evaluate` and `modqn render` play.
        mu_key, env_key = jax.random.split(jax.random.fold_in(self.step_root, int(self.state.time)))
        action = self.policy.act(np.asarray(self.obs)[None], self.priorities, keys=mu_key[None])
        self.decision_values = self.policy.last_decision_values[0]
        self.obs, self.state, reward, terminated, truncated, _ = self._step(
            env_key, self.state, int(action[0]), self.env_params
        )
        self.returns += np.asarray(reward)
        if bool(terminated) or bool(truncated):
            self.next_episode()

    def frame(self, size: int = 300) -> np.ndarray:
        return compose_frame(
            self.state, np.asarray(self.obs), self.decision_values, self.priorities, size=size
        )

    def status_lines(self) -> list[str]:
        lines = []
        for i, name in enumerate(OBJECTIVE_NAMES):
            mark = ">" if i == self.selected else " "
            off = " (off)" if self.priorities[i] == 0 else ""
            lines.append(
                f"{mark} {name}: p={self.priorities[i]:.1f}{off}  "
                f"d={self.decision_values[i]:.2f}  sum={self.returns[i]:.1f}"
            )
        state = "paused" if self.paused else f"step {int(self.state.time)}"
        return [*lines, f"layout {self.episode}, {state}", *LEGEND]


def play(
    run,
    priorities=None,
    seed_index: int = 0,
    fps: int = 20,
    size: int = 300,
    max_frames: int | None = None,
    keys: list[str] | None = None,
) -> PlaySession:
    """Open the window and run until quit (or `max_frames`); `keys` are fed in before frame
    1, 2, ... for scripted sessions. Raises PlayError on a headless machine."""
    check_display()
    import pygame

    session = PlaySession(run, priorities, seed_index)
    pygame.init()
    try:
        screen = pygame.display.set_mode((2 * size, size + 18 * 6))
        pygame.display.set_caption("modqn play: priorities after training")
        font, clock = pygame.font.Font(None, 20), pygame.time.Clock()
        scripted, frames, running = list(keys or []), 0, True
        while running and (max_frames is None or frames < max_frames):
            for event in pygame.event.get():
                if event.type == pygame.QUIT:
                    running = False
                elif event.type == pygame.KEYDOWN:
                    running &= session.handle_key(pygame.key.name(event.key))
            if scripted:
                running &= session.handle_key(scripted.pop(0))
            session.advance()
            screen.fill((255, 255, 255))
            image = session.frame(size)
            screen.blit(pygame.surfarray.make_surface(image.swapaxes(0, 1)), (0, 0))
            for i, line in enumerate(session.status_lines()):
                screen.blit(font.render(line, True, (0, 0, 0)), (6, size + 2 + 16 * i))
            pygame.display.flip()
            clock.tick(fps)
            frames += 1
    finally:
        pygame.quit()
    return session
