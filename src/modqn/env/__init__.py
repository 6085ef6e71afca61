"""The Cleaner environment in JAX (docs/cleaner.md): jittable, vmappable, gymnax-style."""

from modqn.env.cleaner import Cleaner
from modqn.env.dynamics import StepFacts, transition
from modqn.env.layout import make_state, reset_state
from modqn.env.observation import render_observation
from modqn.env.types import EnvParams, EnvState

__all__ = [
    "Cleaner",
    "EnvParams",
    "EnvState",
    "StepFacts",
    "make_state",
    "render_observation",
    "reset_state",
    "transition",
]
