"""The foundations every layer may import: the one error format (:mod:`~recast_rl.core.validation`), atomic
writes (:mod:`~recast_rl.core.atomic`) and torch's thread settings (:mod:`~recast_rl.core.threads`)."""
