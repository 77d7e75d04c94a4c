"""The recipe commands that README.md and docs/*.md show still parse against the recipes' configs.

Every ``python recipes/NAME.py ...`` (or ``torchrun ... recipes/NAME.py ...``) in a code block or an
inline code span, for a recipe with a Hydra config (``recipes/configs/NAME.yaml``), is composed with
Hydra's own compose API and override parser: a ``key=value`` or ``~key`` naming an option the config
does not have fails there, and the top-level name of a ``+key=value`` / ``++key=value`` (which Hydra
would add silently) must be one of the config's options or config groups. ``...`` and ``<...>``
placeholders are skipped; a sweep (``-m seed=0,1,2``) is composed at its first value.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from recast_rl.envs.config_groups import register_env_groups

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "recipes" / "configs"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
_INLINE = re.compile(r"`([^`]*?recipes/\w+\.py[^`]*?)`")
_RECIPE = re.compile(r"(?:^|\s)(?:\S*python\S*|torchrun(?:\s+--\S+)*)\s+recipes/(\w+)\.py\b(.*)")
_SHELL_END = {"&&", "||", "|", ";", ">", ">>"}
#: a Hydra override as a command line spells it: key=value, +key=value, ++key=value, ~key (a key is a dotted name)
_OVERRIDE = re.compile(r"^(?:(?:\+\+|\+|~)?[A-Za-z_][\w.@/-]*=|~[A-Za-z_][\w.@/-]*$)")


@dataclass(frozen=True)
class DocCommand:
    doc: str
    line: int
    recipe: str
    overrides: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.doc}:{self.line}: recipes/{self.recipe}.py {' '.join(self.overrides)}"


def _code_lines(text: str) -> list[tuple[int, str]]:
    """(line number, text) of every shell line in the fenced blocks (``\\`` continuations joined) and of
    every inline code span."""
    out = []
    for block in _FENCE.finditer(text):
        first = text.count("\n", 0, block.start(1)) + 1
        joined, start = "", None
        for offset, line in enumerate(block.group(1).split("\n")):
            start = first + offset if start is None else start
            if line.rstrip().endswith("\\"):
                joined += line.rstrip()[:-1] + " "
                continue
            out.append((start, joined + line))
            joined, start = "", None
    prose = _FENCE.sub(lambda block: "\n" * block.group(0).count("\n"), text)  # line numbers kept
    for span in _INLINE.finditer(prose):
        out.append((prose.count("\n", 0, span.start()) + 1, span.group(1).replace("\n", " ")))
    return out


def _overrides(rest: str) -> tuple[str, ...]:
    try:
        tokens = shlex.split(rest, comments=True)
    except ValueError:  # an unbalanced quote in prose: take the words as they are
        tokens = rest.split()
    kept = []
    for token in tokens:
        if token in _SHELL_END:
            break
        if not _OVERRIDE.match(token):  # placeholders (..., <...>), flags (-m, --help), prose in a comment
            continue
        key, _, value = token.partition("=")
        kept.append(f"{key}=null" if "..." in value else token)
    return tuple(kept)


def doc_commands(docs: list[Path] = DOCS, text_of=lambda p: p.read_text()) -> list[DocCommand]:
    """Every recipe command the docs show, for the recipes that have a Hydra config."""
    commands = []
    for doc in docs:
        for line, code in _code_lines(text_of(doc)):
            match = _RECIPE.search(code)
            if match and (CONFIGS / f"{match.group(1)}.yaml").is_file():
                commands.append(DocCommand(doc.name, line, match.group(1), _overrides(match.group(2))))
    return commands


def _first_of_sweeps(overrides: tuple[str, ...]) -> list[str]:
    """Each sweep override (``seed=0,1,2``) at its first value, the others as written."""
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    out = []
    for text, override in zip(overrides, parsed, strict=True):
        if override.is_sweep_override():
            prefix = text[: len(text) - len(text.lstrip("+~"))]
            out.append(f"{prefix}{override.get_key_element()}={next(override.sweep_string_iterator())}")
        else:
            out.append(text)
    return out


def check_command(command: DocCommand) -> None:
    """Compose ``command`` with Hydra; raise naming the command and the option Hydra or the name check refused."""
    register_env_groups()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        base = compose(config_name=command.recipe)
        groups = set(GlobalHydra.instance().config_loader().list_groups(""))
        options = set(OmegaConf.to_container(base, resolve=False)) | groups
        for override in OverridesParser.create().parse_overrides(list(command.overrides)):
            if override.is_add() or override.is_force_add():
                top = override.key_or_group.split("@")[0].split(".")[0].lstrip("/")
                if top not in options:
                    raise AssertionError(f"{command}: {override.input_line!r} adds {top!r}, which is not an option "
                                         f"of recipes/configs/{command.recipe}.yaml (options: {sorted(options)})")
        try:
            compose(config_name=command.recipe, overrides=_first_of_sweeps(command.overrides))
        except Exception as err:
            raise AssertionError(f"{command}: {type(err).__name__}: {err}") from err
    GlobalHydra.instance().clear()


COMMANDS = doc_commands()


def test_the_docs_show_recipe_commands():
    recipes = {c.recipe for c in COMMANDS}
    assert {"train", "evaluate", "collect_demos", "demo"} <= recipes, recipes
    assert len(COMMANDS) >= 20


@pytest.mark.parametrize("command", COMMANDS, ids=str)
def test_a_documented_command_parses(command):
    check_command(command)


@pytest.mark.parametrize(("line", "refused"), [
    ("python recipes/train.py data=d out_dir=o no_such_option=1", "no_such_option"),
    ("python recipes/train.py data=d out_dir=o +no_such_option.field=1", "no_such_option"),
    ("python recipes/evaluate.py '++no_such_option={a: 1}' episodes=5", "no_such_option"),
    ("python recipes/demo.py '~arms.no_such_arm'", "no_such_arm"),
    ("python recipes/train.py -m data=d out_dir=o seeds=0,1,2", "seeds"),
    ("python recipes/collect_demos.py env=NoSuchEnv out_dir=o", "NoSuchEnv"),
])
def test_an_unknown_option_in_a_doc_fails(tmp_path, line, refused):
    doc = tmp_path / "doc.md"
    doc.write_text(f"Run:\n\n```bash\n{line}   # a comment\n```\n")
    (command,) = doc_commands([doc])
    with pytest.raises(AssertionError, match=refused):
        check_command(command)


def test_commands_are_read_from_blocks_continuations_and_inline_spans(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("Text `python recipes/train.py ... resume=true` and\n\n```bash\n"
                   ".venv/bin/python recipes/evaluate.py 'envs=[PushCube]' \\\n    episodes=5 videos=0  # note\n"
                   "python recipes/plot_runs.py a b --out c.png\n```\n")
    found = {(c.recipe, c.overrides) for c in doc_commands([doc])}
    assert found == {("train", ("resume=true",)), ("evaluate", ("envs=[PushCube]", "episodes=5", "videos=0"))}
