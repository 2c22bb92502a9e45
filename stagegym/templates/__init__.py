"""Templates a newcomer copies to add a task (env.py) or a reward plugin (reward.py)."""
