"""Shared fixtures; invalid operations, overflow, division by zero raise: silent NaNs are bugs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import strategies as st

from assemblage.defaults import bundled_image
from assemblage.gp.primitives import FUNCTIONS, TERMINALS
from assemblage.gp.tree import Tree

np.seterr(all="raise", under="ignore")  # underflow to zero is not a bug; NaN and overflow are

FIGURE_2 = {
    "type": "Max(1.79, +(image, x))",
    "rotation": "Min(x, -(1.8, sin(max(y, 1.9))))",
    "size": "Min(y, -(min(x, x), sin(max(x, 1.9))))",
    "x": "abs(x)",
    "y": "-(sin(y), x)",
}


@pytest.fixture(scope="session")
def astronaut():
    from assemblage import ImageCanvas

    return ImageCanvas.open(bundled_image("astronaut"))


def _leaf():
    return st.one_of(
        st.sampled_from(TERMINALS).map(lambda t: (t,)),
        st.floats(allow_nan=False, allow_infinity=False, width=64).map(lambda v: (v,)),
        st.floats(-3, 3).map(lambda v: (v,)),
    )


def _node(children):
    def build(name):
        return st.tuples(*[children] * FUNCTIONS[name].arity).map(
            lambda kids: (name,) + tuple(tok for kid in kids for tok in kid)
        )

    return st.sampled_from(sorted(FUNCTIONS)).flatmap(build)


#: Arbitrary trees: any function, any terminal, any finite float constant.
trees = st.recursive(_leaf(), _node, max_leaves=40).map(Tree)
