"""Closed-loop rollouts of a whole population: `neuroevo.rollouts.eager` (plain torch, the
reference) and `neuroevo.rollouts.engine` (the compiled rollout)."""
