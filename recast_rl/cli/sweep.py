"""Hydra multirun (``-m``): each job of a sweep writes its own folder.

``python recipes/train.py -m seed=0,1,2 out_dir=runs/x`` would send three runs to one ``out_dir``
(the second refused only after the first finished, a store resumed by the wrong job). Under
``-m`` a recipe's output folder must interpolate every swept key (``out_dir=runs/x/seed${seed}``;
a config group such as ``env`` as ``${hydra:runtime.choices.env}``) or the job number
(``${hydra:job.num}``); :func:`check_sweep_output` refuses it otherwise, before anything is written.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

#: interpolations that differ in every job of a sweep
PER_JOB = ("${hydra:job.num}", "${hydra:job.id}", "${hydra:job.override_dirname}")


def swept_keys(argv: Sequence[str]) -> list[str]:
    """The keys a command line sweeps (``seed=0,1,2``, ``lr=range(1,3)``, ``env=glob(*)``), in order."""
    parser, keys = OverridesParser.create(), []
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            continue  # -m, --config-name X, ... (a flag's value has no '=' or is not a sweep)
        try:
            (override,) = parser.parse_overrides([arg])
        except OverrideParseException:
            continue  # Hydra itself reports it
        if override.is_sweep_override():
            keys.append(override.key_or_group)
    return keys


def config_swept_keys() -> list[str]:
    """The keys ``hydra.sweeper.params`` sweeps (a value with ``,``)."""
    params = OmegaConf.select(HydraConfig.get(), "sweeper.params") or {}
    return [str(k) for k, v in params.items() if "," in str(v)]


def check_sweep_output(cfg: DictConfig, key: str, argv: Sequence[str] | None = None) -> None:
    """Under ``-m``, refuse an output folder ``cfg.<key>`` that every job of the sweep would share."""
    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return
    raw = str(OmegaConf.to_container(cfg, resolve=False)[key])
    if any(marker in raw for marker in PER_JOB):
        return
    swept = swept_keys(sys.argv[1:] if argv is None else argv) + config_swept_keys()
    choices = HydraConfig.get().runtime.choices
    spelled = {k: f"${{hydra:runtime.choices.{k}}}" if k in choices else f"${{{k}}}" for k in dict.fromkeys(swept)}
    shared = [k for k, interpolation in spelled.items() if interpolation not in raw]
    if shared:
        example = raw.rstrip("/") + "/" + "_".join(f"{k.split('.')[-1]}{spelled[k]}" for k in shared)
        raise ValueError(f"{key}={raw!r} is the same folder for every job of this -m sweep over {shared}: "
                         f"interpolate the swept values, e.g. {key}='{example}' (or ${{hydra:job.num}})")
