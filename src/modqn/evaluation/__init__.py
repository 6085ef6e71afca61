"""Evaluation: greedy rollouts under priorities, MORL metrics, reports, the paper's numbers and
plots."""
