"""Speed benchmarks of the environment and the learner."""
