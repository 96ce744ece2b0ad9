"""FastGenerator: scalar integers drawn as NumPy's Generator draws them, bit for bit."""

import numpy as np
import pytest

from assemblage.gp import gen_ramped, mut_one, mut_subtree
from assemblage.gp.generate import FastGenerator, fast, generator, random_tree

SPANS = [1, 2, 3, 5, 7, 10, 13, 31, 100, 1000, 2**16, 2**31 - 1, 2**31, 2**32 - 1, 2**32]
BIG = [2**32 + 1, 2**40, 2**63]


def _draws(rng, script):
    """Mixed draws: integers of many ranges (some from a negative low, with NumPy ints as
    bounds), standard uniforms, arrays of them and uniforms in a range."""
    out = []
    for kind, arg in script:
        if kind == "int":
            out.append(int(rng.integers(arg)))
        elif kind == "lohi":
            out.append(int(rng.integers(np.int64(-arg), arg + 7)))
        elif kind == "random":
            out.append(float(rng.random()))
        elif kind == "array":
            out.extend(rng.random(arg).tolist())
        else:
            out.append(float(rng.uniform(0.25, 4.0)))
    return out


@pytest.mark.parametrize("seed", [0, 1, 7, 12345, 2**62 + 11])
def test_mixed_draws_equal_the_generators(seed):
    plan = np.random.default_rng(seed + 1)
    kinds = ["int", "int", "int", "lohi", "random", "array", "uniform"]
    script = []
    for _ in range(3000):
        kind = kinds[plan.integers(len(kinds))]
        if kind in ("int", "lohi"):
            arg = SPANS[plan.integers(len(SPANS))]
        else:
            arg = int(plan.integers(0, 9))
        script.append((kind, arg))
    want = _draws(np.random.default_rng(seed), script)
    got = _draws(FastGenerator(np.random.default_rng(seed)), script)
    assert got == want


@pytest.mark.parametrize("high", BIG)
def test_ranges_past_32_bits_go_to_the_generator_with_the_pending_half(high):
    script = [("int", 5), ("int", high), ("int", 5), ("int", 9), ("int", high), ("random", 0)]
    plain, quick = np.random.default_rng(3), FastGenerator(np.random.default_rng(3))
    want = [plain.integers(a) if k == "int" else plain.random() for k, a in script]
    got = [quick.integers(a) if k == "int" else quick.random() for k, a in script]
    assert [float(x) for x in got] == [float(x) for x in want]


def test_wrapping_a_used_generator_takes_over_its_pending_half():
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    a.integers(10), b.integers(10)  # each holds the high half of its first output
    quick = FastGenerator(b)
    assert [int(a.integers(10)) for _ in range(50)] == [quick.integers(10) for _ in range(50)]


def test_a_range_of_one_takes_no_draw_and_an_empty_one_is_refused():
    plain, quick = np.random.default_rng(9), FastGenerator(np.random.default_rng(9))
    assert quick.integers(1) == 0 and quick.integers(4, 5) == 4
    assert quick.integers(100) == plain.integers(100)
    with pytest.raises(ValueError):
        quick.integers(0)
    with pytest.raises(ValueError):
        quick.integers(5, 3)


def test_other_bit_generators_are_left_as_they_are():
    rng = np.random.Generator(np.random.MT19937(1))
    assert fast(rng) is rng
    with pytest.raises(TypeError):
        FastGenerator(rng)
    bits = np.random.PCG64(1)
    assert isinstance(generator(bits), np.random.Generator)  # its owner may draw from it too
    given = np.random.default_rng(1)
    assert generator(given) is given
    assert isinstance(generator(4), FastGenerator)


def test_trees_grown_and_mutated_equal_the_plain_generators():
    for seed in range(20):
        plain, quick = np.random.default_rng(seed), fast(np.random.default_rng(seed))
        a = [random_tree(plain) for _ in range(5)] + gen_ramped(6, rng=plain)
        b = [random_tree(quick) for _ in range(5)] + gen_ramped(6, rng=quick)
        assert a == b
        a = [mut_subtree(t, rng=plain, probability=0.1) for t in a] + [mut_one(a[0], rng=plain)]
        b = [mut_subtree(t, rng=quick, probability=0.1) for t in b] + [mut_one(b[0], rng=quick)]
        assert a == b
        assert plain.random() == quick.random()
