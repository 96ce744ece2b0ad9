"""Parsing and formatting the paper's notation."""

from __future__ import annotations

import pytest
from hypothesis import given, settings

from assemblage.errors import ParseError
from assemblage.gp import format_tree, parse
from assemblage.gp.tree import Tree
from tests.conftest import FIGURE_2, trees


@given(trees)
@settings(max_examples=300, deadline=None)
def test_format_then_parse_is_identity(tree):
    assert parse(format_tree(tree)) == tree


def test_figure_2_parses_case_insensitively():
    t = parse(FIGURE_2["type"])
    assert t.tokens == ("max", 1.79, "+", "image", "x")
    assert format_tree(t) == "max(1.79, +(image, x))"
    assert parse("MAX(1.79, +(IMAGE, X))") == t
    assert format_tree(parse(FIGURE_2["rotation"])) == "min(x, -(1.8, sin(max(y, 1.9))))"
    assert parse("GetElliptical").tokens == ("getelliptical",)


def test_paper_typography_and_signs():
    # The paper prints minus as an en dash; '-' before '(' is the function, before a digit a sign.
    assert parse("–(sin(y), x)") == parse("-(sin(y), x)")
    assert parse("×(x, -0.5)").tokens == ("*", "x", -0.5)
    assert parse("-(-1.5, +2)").tokens == ("-", -1.5, 2.0)
    assert parse("  + ( x ,\n y )  ").tokens == ("+", "x", "y")
    assert parse("1e-3").tokens == (0.001,)
    assert parse("x()").tokens == ("x",)


def test_tree_structure():
    t = parse("max(1.79, +(image, x))")
    assert t.size == 5 and t.depth == 2
    assert t.children(0) == [1, 2]
    assert t.subtree(2) == parse("+(image, x)")
    assert t.replace(2, parse("y")) == parse("max(1.79, y)")
    assert t.node_depths() == (0, 1, 1, 2, 2)
    with pytest.raises(ValueError):
        Tree(("max", "x"))
    with pytest.raises(ValueError):
        Tree(("x", "y"))


@pytest.mark.parametrize(
    "text, position, words",
    [
        ("max(1, 2", 8, "expected ')'"),
        ("max(1 2)", 6, "expected ','"),
        ("foo(x)", 0, "unknown name 'foo'"),
        ("max(x)", 5, "takes 2 arguments, got 1"),
        ("sin(x, y)", 5, "got more"),
        ("sin(x))", 6, "unexpected ')'"),
        ("", 0, "text ended"),
        ("x y", 2, "unexpected 'y'"),
        ("+(x, )", 5, "missing argument 2"),
        ("max(,x)", 4, "missing argument 1"),
        ("sin x", 4, "expected '('"),
        ("x(1)", 1, "takes no arguments"),
        ("$", 0, "unexpected '$'"),
        ("1e999", 0, "not finite"),
    ],
)
def test_parse_errors_name_the_position(text, position, words):
    with pytest.raises(ParseError) as info:
        parse(text)
    e = info.value
    assert e.position == position
    assert words in str(e)
    assert f"position {position}" in str(e)
    assert "\n" not in str(e)


def test_deep_nesting_is_an_error_not_a_crash():
    text = "sin(" * 5000 + "x" + ")" * 5000
    with pytest.raises(ParseError, match="nests deeper"):
        parse(text)
