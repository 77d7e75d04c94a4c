"""What the Hydra recipes share: ``--help`` built from a recipe's config (:mod:`~recast_rl.cli.recipe_help`),
the check that a multirun gives each job its own output directory (:mod:`~recast_rl.cli.sweep`), and the
sweep scripts' one row per job with the table of a sweep's rows (:mod:`~recast_rl.cli.rows`)."""
