"""The Hydra commands that README.md and docs/*.md show still parse against their configs.

Every ``python recipes/NAME.py ...`` (or ``torchrun ... recipes/NAME.py ...``) in a code block or an
inline code span, for a recipe with a Hydra config (``recipes/configs/NAME.yaml``), and every
``python scripts/NAME.py ...`` / ``python benchmarks/NAME.py ...`` of a Hydra app (``scripts/configs/NAME.yaml``,
``benchmarks/configs/NAME.yaml``; these also in docs/experiments/*.md) is composed with
Hydra's own compose API and override parser: a ``key=value`` or ``~key`` naming an option the config
does not have fails there, and the top-level name of a ``+key=value`` / ``++key=value`` (which Hydra
would add silently) must be one of the config's options or config groups. ``...`` and ``<...>``
placeholders are skipped; a sweep (``-m seed=0,1,2``) is composed at its first value. A ``--flag`` must be one
of Hydra's (``-m``, ``--cfg``, ...) or, for a sweep app, ``--table`` (its table of results, no run).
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
#: the folders whose Hydra apps the docs show, each with its configs in FOLDER/configs
APP_FOLDERS = ("recipes", "scripts", "benchmarks")
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: the experiment logs, read for the sweep apps' commands (their recipe commands record what ran at the time)
EXPERIMENT_DOCS = sorted((ROOT / "docs" / "experiments").glob("*.md"))
#: Hydra's own command-line flags
HYDRA_FLAGS = {"-m", "--multirun", "-c", "--cfg", "-p", "--package", "--resolve", "-h", "--help", "--hydra-help",
               "-i", "--info", "-cn", "--config-name", "-cp", "--config-path", "-cd", "--config-dir", "--version",
               "-sc", "--shell-completion", "--experimental-rerun"}
#: the flags a sweep app (scripts/, benchmarks/) takes besides Hydra's
SWEEP_APP_FLAGS = {"--table"}

_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
_INLINE = re.compile(r"`([^`]*?(?:recipes|scripts|benchmarks)/\w+\.py[^`]*?)`")
_RECIPE = re.compile(r"(?:^|\s)(?:\S*python\S*|torchrun(?:\s+--\S+)*)\s+(recipes|scripts|benchmarks)/(\w+)\.py\b(.*)")
_SHELL_END = {"&&", "||", "|", ";", ">", ">>"}
#: a Hydra override as a command line spells it: key=value, +key=value, ++key=value, ~key (a key is a dotted name)
_OVERRIDE = re.compile(r"^(?:(?:\+\+|\+|~)?[A-Za-z_][\w.@/-]*=|~[A-Za-z_][\w.@/-]*$)")


@dataclass(frozen=True)
class DocCommand:
    doc: str
    line: int
    recipe: str
    overrides: tuple[str, ...]
    folder: str = "recipes"
    flags: tuple[str, ...] = ()

    @property
    def configs(self) -> Path:
        return ROOT / self.folder / "configs"

    def __str__(self) -> str:
        return f"{self.doc}:{self.line}: {self.folder}/{self.recipe}.py {' '.join(self.flags + self.overrides)}"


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


def _tokens(rest: str) -> list[str]:
    """The command's words up to the first shell operator."""
    try:
        tokens = shlex.split(rest, comments=True)
    except ValueError:  # an unbalanced quote in prose: take the words as they are
        tokens = rest.split()
    return tokens[:next((i for i, t in enumerate(tokens) if t in _SHELL_END), len(tokens))]


def _overrides(rest: str) -> tuple[str, ...]:
    kept = []
    for token in _tokens(rest):
        if not _OVERRIDE.match(token):  # placeholders (..., <...>), flags (-m, --help), prose in a comment
            continue
        key, _, value = token.partition("=")
        kept.append(f"{key}=null" if "..." in value else token)
    return tuple(kept)


def _flags(rest: str) -> tuple[str, ...]:
    return tuple(t.partition("=")[0] for t in _tokens(rest) if t.startswith("-"))


def doc_commands(docs: list[Path] = DOCS, text_of=lambda p: p.read_text(),
                 folders: tuple[str, ...] = APP_FOLDERS) -> list[DocCommand]:
    """Every command the docs show of a Hydra app in ``folders`` (one with a config)."""
    commands = []
    for doc in docs:
        for line, code in _code_lines(text_of(doc)):
            match = _RECIPE.search(code)
            if match and match.group(1) in folders and (ROOT / match.group(1) / "configs" /
                                                        f"{match.group(2)}.yaml").is_file():
                folder, name, rest = match.groups()
                commands.append(DocCommand(doc.name, line, name, _overrides(rest), folder, _flags(rest)))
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
    allowed = HYDRA_FLAGS | (SWEEP_APP_FLAGS if command.folder != "recipes" else set())
    unknown = [flag for flag in command.flags if flag not in allowed]
    if unknown:
        raise AssertionError(f"{command}: {unknown} is not a flag of this Hydra app (its options are key=value)")
    if "--table" in command.flags:
        return  # the table of results files: nothing to compose
    register_env_groups()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(command.configs), version_base=None):
        base = compose(config_name=command.recipe)
        groups = set(GlobalHydra.instance().config_loader().list_groups(""))
        options = set(OmegaConf.to_container(base, resolve=False)) | groups
        for override in OverridesParser.create().parse_overrides(list(command.overrides)):
            if override.is_add() or override.is_force_add():
                top = override.key_or_group.split("@")[0].split(".")[0].lstrip("/")
                if top not in options:
                    raise AssertionError(f"{command}: {override.input_line!r} adds {top!r}, which is not an option of "
                                         f"{command.folder}/configs/{command.recipe}.yaml (options: {sorted(options)})")
        try:
            compose(config_name=command.recipe, overrides=_first_of_sweeps(command.overrides))
        except Exception as err:
            raise AssertionError(f"{command}: {type(err).__name__}: {err}") from err
    GlobalHydra.instance().clear()


COMMANDS = doc_commands() + doc_commands(EXPERIMENT_DOCS, folders=("scripts", "benchmarks"))


def test_the_docs_show_recipe_commands():
    recipes = {c.recipe for c in COMMANDS}
    assert {"train", "evaluate", "collect_demos", "demo"} <= recipes, recipes
    assert {("scripts", "memory_sweep"), ("benchmarks", "recall")} <= {(c.folder, c.recipe) for c in COMMANDS}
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
    ("python scripts/memory_sweep.py -m seed=0,1 no_such_option=1", "no_such_option"),
    ("python scripts/memory_sweep.py --sets paper --seeds 0,1", "--sets"),
    ("python benchmarks/recall.py --preset tiny --seeds 0,1,2", "--preset"),
    ("python recipes/train.py --table x", "--table"),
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
