"""The recipes' Hydra search path (``pkg://recast_rl.configs``).

``env/``: the env configs (the top-level ``envs/``); ``recipes/``: the recipe configs (``recipes/configs/``).
"""
