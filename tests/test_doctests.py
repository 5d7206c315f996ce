"""The docstring examples run (they are part of the documentation)."""

import doctest
import importlib

import pytest


@pytest.mark.parametrize("name", [
    "moth_ocp.model._params", "moth_ocp.data._features", "moth_ocp.model._model",  # their docstrings
])
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name))
    assert result.attempted > 0 and result.failed == 0
