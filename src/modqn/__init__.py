"""Modular multi-objective deep RL with decision values, and the Cleaner benchmark."""
