"""The ``Examples`` blocks of the entry points a newcomer meets first run as written (doctest)."""

from __future__ import annotations

import doctest

import pytest

from recast_rl.data.demo_store import DemoStore
from recast_rl.policy import RecastPolicy


def _run_examples(obj) -> None:
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    (test,) = finder.find(obj, globs={obj.__name__: obj})
    assert test.examples, f"{obj.__qualname__} has no Examples block"
    runner.run(test)
    assert runner.failures == 0, f"{runner.failures} example(s) of {obj.__qualname__} failed (output above)"


@pytest.mark.parametrize("obj", [RecastPolicy, DemoStore], ids=lambda o: o.__name__)
def test_docstring_examples_run(obj):
    _run_examples(obj)


def test_make_env_example_runs():
    from recast_rl.envs.factory import make_env

    _run_examples(make_env)


def test_the_recall_task_example_runs():
    from recast_rl.benchmarks import recall

    _run_examples(recall)
