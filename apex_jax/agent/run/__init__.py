"""`python -m apex_jax.agent.run`: fly one task with the agent runtime (`__main__`)."""
