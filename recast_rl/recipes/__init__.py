"""The recipes' option schemas (:mod:`recast_rl.recipes.schemas`): one typed dataclass per recipe config."""
