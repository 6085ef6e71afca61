"""`python -m modqn`: the `modqn` command, where no console script is installed."""

from modqn.cli import console

console()
