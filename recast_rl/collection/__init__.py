"""Demo collection: scripted experts through ``make_env(per_step=True)`` into a ``DemoStore``
(:mod:`~recast_rl.collection.demos`; ``recipes/collect_demos.py`` is its command line)."""
