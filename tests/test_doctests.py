"""The examples in the public docstrings run (doctest) and give what they show."""

from __future__ import annotations

import doctest

import pytest

import cbfqp.config
import cbfqp.safety_filter

MODULES = [cbfqp.config, cbfqp.safety_filter]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_docstring_examples_run(module) -> None:
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0, result
