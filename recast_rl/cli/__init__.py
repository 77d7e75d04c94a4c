"""What the Hydra recipes share: ``--help`` built from a recipe's config (:mod:`~recast_rl.cli.recipe_help`)
and the check that a multirun gives each job its own output directory (:mod:`~recast_rl.cli.sweep`)."""
