"""Environment classes; ``stagegym.envs.registry.ENVS`` lists every registered one."""
