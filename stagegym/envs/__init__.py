"""Environment classes. ``stagegym.envs.registry`` registers them; ``stagegym.env_ids()`` lists the ids."""
